"""Every interface of the robot-side system, with its contract, in one place.

The simulated world (``sim``) and the real robot (``sg.hardware``) implement these; the one loop
(``sg.runtime.loop.GreeterLoop``) and the perception stack use nothing else of them. Each
contract below is checked, for every registered backend, by ``tests/contracts/``.

    Camera -> Detector -> Tracker -> PoseEstimator -> Recognizer      (the Perception stack)
                                                          -> Policy -> Robot
    uncertain windows -> Miner (online);  segments -> Labeler (offline)
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, Sequence, runtime_checkable

from sg.core.skeleton import BodyHandLayout
from sg.core.types import (Command, Detections, Frame, LabeledClip, PersonPose, Prediction, RobotState, Segment,
                           Track, Window)

if TYPE_CHECKING:  # type hints only: these modules import this one
    from sg.control.observation import GreeterObservation
    from sg.perception.stack import PerceptionOutput
    from sg.runtime.loop import LoopStep


@runtime_checkable
class Camera(Protocol):
    """A source of frames: the simulated head camera, OpenCV, RealSense.

    Contract: ``read`` returns a ``Frame`` whose ``t`` strictly increases from call to call, whose
    ``rgb`` is (H, W, 3) uint8 and whose ``size`` is (W, H); ``depth``, when present, is (H, W)
    float metres. It raises ``TimeoutError`` when no frame arrives in time (the loop counts a dropped
    frame and goes on) and ``EOFError`` when a finite source (a video) has no more frames.
    ``close`` releases the device and is safe to call twice.
    """

    def read(self) -> Frame:
        """The next frame."""
        ...

    def close(self) -> None:
        """Release the device."""
        ...


@runtime_checkable
class Detector(Protocol):
    """Finds people in a frame.

    Contract: ``detect`` returns ``Detections`` for that frame only: ``xyxy`` (N, 4) float pixels
    with x0 < x1 and y0 < y1 inside the image, ``score`` (N,) in [0, 1]; N = 0 is a valid answer.
    It keeps no state a caller must reset.
    """

    def detect(self, frame: Frame) -> Detections:
        """Person boxes and scores."""
        ...


@runtime_checkable
class Tracker(Protocol):
    """Associates detections over time.

    Contract: ``update`` returns the confirmed tracks of this frame, each with an ``int`` id that
    stays the same while the person stays in view; ids are unique within a frame. ``reset`` forgets
    every track, so the next update starts afresh.
    """

    def update(self, detections: Detections, frame: Frame) -> list[Track]:
        """Confirmed tracks in this frame."""
        ...

    def reset(self) -> None:
        """Forget all tracks."""
        ...


@runtime_checkable
class PoseEstimator(Protocol):
    """Whole-body keypoints for each tracked person.

    Contract: ``estimate`` returns one ``PersonPose`` per track, in track order, with
    ``track_id`` of its track and ``keypoints`` (133, 3) float32 in the COCO-WholeBody layout: (x, y)
    pixels and a confidence in [0, 1] (0 for a keypoint it did not find); ``face`` is (yaw, pitch,
    confidence); ``distance`` is metres, or NaN when unknown. Nothing
    else about the person (labels, true positions) may be in it.
    """

    def estimate(self, frame: Frame, tracks: Sequence[Track]) -> list[PersonPose]:
        """One pose per track."""
        ...


@runtime_checkable
class Recognizer(Protocol):
    """Classifies skeleton windows (``sg.recognition.recognizer.Recognizer``, torch or ONNX).

    Contract: ``predict`` returns one ``Prediction`` per window, in order and with the window's
    ``track_id``, from one batched call; ``fused``, ``body`` and ``hand`` are probabilities over
    ``classes`` (each sums to 1) and ``u`` lies in [0, 1]. An empty list gives an
    empty list. ``window`` and ``stride`` are frames, ``layout`` the skeleton layout it was trained on.
    """

    classes: tuple[str, ...]
    layout: BodyHandLayout
    window: int
    stride: int

    def predict(self, windows: Sequence[Window]) -> list[Prediction]:
        """One prediction per window."""
        ...


@runtime_checkable
class Perception(Protocol):
    """Turns a frame into people with gestures (``sg.perception.stack.PerceptionStack``)."""

    def step(self, frame: Frame) -> "PerceptionOutput":
        """The people, windows and predictions of this frame."""
        ...

    def reset(self) -> None:
        """Forget every track."""
        ...


@runtime_checkable
class Policy(Protocol):
    """Maps what the robot perceives to greeter behaviour, one decision per frame.

    Contract: ``decide`` returns at most one ``Command`` per call, or None to keep doing what the
    robot does. It never commands an approach toward a person whose latest gesture is ``stop``,
    never acts on a prediction below its threshold, and is deterministic given its inputs.
    ``reset`` forgets all per-episode memory (between trials).
    """

    def decide(self, obs: "GreeterObservation", now: float) -> Command | None:
        """The command to execute now, or None."""
        ...

    def reset(self) -> None:
        """Forget all per-episode memory."""
        ...


@runtime_checkable
class Robot(Protocol):
    """Executes behaviours on its own sensing and reports its state (the G1, real or simulated).

    Contract: the robot steers on what ``observe`` tells it and on its own odometry; nothing else
    about the people reaches it. ``execute(HALT)`` stops all base motion at once. An approach
    ends no closer than ``sg.control.safety.approach_stop_distance`` to the perceived person, and the
    base stops by itself when perception goes silent (the watchdog). ``reset`` stops and forgets
    people, plans and odometry; ``close`` stops the base and is safe to call twice.
    """

    def observe(self, now: float, people: Sequence, fresh_prediction: bool) -> None:
        """The latest perception: people (``track_id``, ``distance``, ``xyxy``, ``last_seen``), and
        whether the recognizer produced a prediction this frame (the watchdog's heartbeat)."""
        ...

    def execute(self, command: Command) -> None:
        """Start a behaviour."""
        ...

    def tick(self, now: float | None = None) -> None:
        """One control step at ``now`` (watchdog, safety checks, approach, arm phases)."""
        ...

    def state(self) -> RobotState:
        """The robot's current state."""
        ...

    def reset(self, now: float = 0.0) -> None:
        """Stop and forget people, plans and odometry (between trials)."""
        ...

    def close(self) -> None:
        """Stop the base and release the connection."""
        ...


@runtime_checkable
class Miner(Protocol):
    """Saves uncertain moments (``sg.adaptation.segments.miner.SegmentMiner``).

    Contract: it never blocks the loop on a slow disk beyond one frame's copy, and what it has
    acknowledged survives a crash.
    """

    def add_frame(self, frame: Frame) -> None:
        """Buffer one RGB frame for the clips."""
        ...

    def observe(self, window: Window, prediction: Prediction) -> None:
        """Consider one classified window."""
        ...


@runtime_checkable
class Labeler(Protocol):
    """Splits a mined segment into single-action clips and names each one (oracle or cloud model).

    Contract: every clip lies inside the segment (``0 <= t_start < t_end <= segment duration``) and
    names a class of the vocabulary; short clips are returned too (the 3 s rule is the caller's).
    A response it cannot use raises ``sg.adaptation.labeling.base.LabelingError``.
    """

    def label(self, segment: Segment) -> list[LabeledClip]:
        """All clips found in the segment."""
        ...


class LoopObserver(Protocol):
    """Watches the loop from outside (scoring, rerun, video, run folders); never changes it."""

    def on_step(self, step: "LoopStep") -> None:
        """Called after every pass of the loop."""
        ...


__all__ = ["Camera", "Detector", "Labeler", "LoopObserver", "Miner", "Perception", "PoseEstimator", "Policy",
           "Recognizer", "Robot"]
