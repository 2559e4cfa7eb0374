"""The perception edges that sim and hardware implement differently."""

from __future__ import annotations

from typing import Protocol, Sequence, runtime_checkable

from sg.types import Detections, Frame, PersonPose, Track


@runtime_checkable
class Camera(Protocol):
    """A source of frames (sim head camera, OpenCV, RealSense)."""

    def read(self) -> Frame:
        """Return the next frame; raise ``TimeoutError`` when none arrives in time."""
        ...

    def close(self) -> None:
        """Release the device."""
        ...


@runtime_checkable
class Detector(Protocol):
    """Finds people in a frame."""

    def detect(self, frame: Frame) -> Detections:
        """Person boxes (xyxy pixels) and scores."""
        ...


@runtime_checkable
class Tracker(Protocol):
    """Associates detections over time."""

    def update(self, detections: Detections, frame: Frame) -> list[Track]:
        """Confirmed tracks in this frame."""
        ...

    def reset(self) -> None:
        """Forget all tracks."""
        ...


@runtime_checkable
class PoseEstimator(Protocol):
    """Whole-body keypoints for each tracked person."""

    def estimate(self, frame: Frame, tracks: Sequence[Track]) -> list[PersonPose]:
        """One pose per track, in the 133-keypoint COCO-WholeBody layout (pixels, confidence)."""
        ...
