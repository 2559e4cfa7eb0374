"""The online perception stack (contract G): Frame -> people with gestures, face presence and a target.

Detector -> Tracker -> PoseEstimator -> per-track windows -> Recognizer, then per-person state
(latest prediction, latest confident label, face presence, distance) and target selection. The
same code runs on the simulated and the real robot; only the detector, tracker, pose estimator
and recognizer passed in differ. Every track that is due is classified in one batched call.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from sg.control.observation import PersonState
from sg.core.interfaces import Detector, PoseEstimator, Recognizer, Tracker
from sg.core.types import Frame, PersonPose, Prediction, Track, Window
from sg.perception.camera_model import D435_COLOR, PinholeCamera
from sg.perception.face_presence import FacePresence, FacePresenceConfig
from sg.perception.target import TargetConfig, TargetSelector
from sg.perception.track_windows import TrackWindows, WindowConfig

TIMING_KEYS = ("detection", "tracking", "pose", "recognition", "selection", "total")


class FrameError(ValueError):
    """A camera frame the perception stack cannot use."""


@dataclass(frozen=True)
class PerceptionConfig:
    """Perception-stack settings; window length, stride and layout follow the recognizer when it has them."""

    windows: WindowConfig = field(default_factory=WindowConfig)
    face: FacePresenceConfig = field(default_factory=FacePresenceConfig)
    target: TargetConfig = field(default_factory=TargetConfig)
    confidence_threshold: float = 0.7   # a prediction at least this confident sets the person's confident_label
    keep_lost_s: float = 0.5            # a person unseen this long still appears in ``people``
    forget_s: float = 2.0               # ... and this long, all their state is dropped
    camera: PinholeCamera = D435_COLOR  # the head camera, for the box-height distance fallback
    person_height_m: float = 1.7        # assumed stature for that fallback; <= 0 disables it
    clock_reset_s: float = 1.0          # time running backwards by more than this means a new clock: start afresh

    def __post_init__(self) -> None:
        if not 0.0 <= self.confidence_threshold <= 1.0:
            raise ValueError(f"PerceptionConfig.confidence_threshold: expected [0, 1], got {self.confidence_threshold}")
        if not 0.0 <= self.keep_lost_s <= self.forget_s:
            raise ValueError(f"PerceptionConfig: need 0 <= keep_lost_s <= forget_s, got {self.keep_lost_s}, {self.forget_s}")


@dataclass(frozen=True)
class PerceptionOutput:
    """What the stack made of one frame."""

    t: float
    tracks: tuple[Track, ...]
    poses: tuple[PersonPose, ...]
    predictions: tuple[Prediction, ...]     # made this frame (often empty: classification runs every stride)
    windows: tuple[Window, ...]             # the windows classified this frame, aligned with predictions
    people: tuple[PersonState, ...]         # everyone in view or recently lost, by track id
    target: int | None                      # track id of the focused person
    timings: dict[str, float]               # seconds per module: detection, tracking, pose, recognition, ...


@dataclass
class _Person:
    xyxy: np.ndarray
    last_seen: float
    distance: float = float("nan")
    prediction: Prediction | None = None
    confident_label: str | None = None


def validate_frame(frame: Frame) -> None:
    """Raise FrameError unless the frame is RGB uint8 (H, W, 3) with a finite time."""
    rgb = getattr(frame, "rgb", None)
    if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        desc = f"{rgb.dtype} array of shape {rgb.shape}" if isinstance(rgb, np.ndarray) else type(rgb).__name__
        raise FrameError(f"Frame.rgb: expected an (H, W, 3) uint8 RGB image, got {desc}")
    if rgb.shape[0] < 2 or rgb.shape[1] < 2:
        raise FrameError(f"Frame.rgb: image of shape {rgb.shape} is too small")
    if not math.isfinite(float(frame.t)):
        raise FrameError(f"Frame.t: expected a finite time in seconds, got {frame.t!r}")
    if frame.depth is not None and np.asarray(frame.depth).shape != rgb.shape[:2]:
        raise FrameError(f"Frame.depth: expected shape {rgb.shape[:2]}, got {np.asarray(frame.depth).shape}")


def estimate_distance(pose: PersonPose, frame: Frame, camera: PinholeCamera, person_height_m: float) -> float:
    """Metres to the person: the pose's own distance, else median depth in the box centre, else box height."""
    if math.isfinite(pose.distance) and pose.distance > 0:
        return float(pose.distance)
    x1, y1, x2, y2 = (float(v) for v in pose.xyxy)
    w, h = frame.size
    if frame.depth is not None:
        cx, cy, hw, hh = (x1 + x2) / 2, (y1 + y2) / 2, (x2 - x1) / 6, (y2 - y1) / 6
        patch = np.asarray(frame.depth)[max(int(cy - hh), 0):min(int(cy + hh) + 1, h),
                                        max(int(cx - hw), 0):min(int(cx + hw) + 1, w)]
        valid = patch[np.isfinite(patch) & (patch > 0)]
        if valid.size:
            return float(np.median(valid))
    if (camera.width, camera.height) != (w, h):
        camera = camera.resized(w, h)
    return camera.distance_from_box(pose.xyxy, person_height_m)


class PerceptionStack:
    """Runs the online perception pipeline one frame at a time."""

    def __init__(
        self,
        detector: Detector,
        tracker: Tracker,
        pose_estimator: PoseEstimator,
        recognizer: Recognizer,
        config: PerceptionConfig = PerceptionConfig(),
    ):
        self.detector, self.tracker, self.pose_estimator, self.recognizer = detector, tracker, pose_estimator, recognizer
        overrides = {name: getattr(recognizer, name) for name in ("window", "stride", "layout") if hasattr(recognizer, name)}
        self.config = replace(config, windows=replace(config.windows, **overrides)) if overrides else config
        self._windows = TrackWindows(self.config.windows)
        self._faces = FacePresence(self.config.face)
        self._selector = TargetSelector(self.config.target)
        self._people: dict[int, _Person] = {}
        self._last_t: float | None = None

    def reset(self) -> None:
        """Forget every person and track (between trials)."""
        self._last_t = None
        self.tracker.reset()
        self._windows.reset()
        self._faces.reset()
        self._selector.reset()
        self._people.clear()

    @property
    def target(self) -> int | None:
        """The current target track id."""
        return self._selector.target

    def step(self, frame: Frame) -> PerceptionOutput:
        """Process one frame."""
        validate_frame(frame)
        t = float(frame.t)
        if self._last_t is not None and t < self._last_t - self.config.clock_reset_s:
            warnings.warn(f"PerceptionStack: frame time went back from {self._last_t:.3f} s to {t:.3f} s; "
                          "treating it as a new clock and forgetting all tracks (call reset() between runs)",
                          RuntimeWarning, stacklevel=2)
            self.reset()
        self._last_t = t if self._last_t is None else max(self._last_t, t)
        clock = time.perf_counter
        t0 = clock()
        detections = self.detector.detect(frame)
        t1 = clock()
        tracks = tuple(self.tracker.update(detections, frame))
        t2 = clock()
        poses = tuple(self.pose_estimator.estimate(frame, tracks)) if tracks else ()
        t3 = clock()
        windows = tuple(self._windows.push(t, poses, frame.size))
        predictions = tuple(self.recognizer.predict(list(windows))) if windows else ()
        t4 = clock()
        if len(predictions) != len(windows):
            raise RuntimeError(f"recognizer returned {len(predictions)} predictions for {len(windows)} windows")
        self._update_people(frame, tracks, poses, windows, predictions)
        people = self._people_in_view(t)
        target = self._selector.select(people, t, frame.size[0])
        t5 = clock()
        timings = dict(zip(TIMING_KEYS, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t5 - t0)))
        return PerceptionOutput(t, tracks, poses, predictions, windows, people, target, timings)

    def _update_people(self, frame: Frame, tracks, poses, windows, predictions) -> None:
        cfg, t = self.config, float(frame.t)
        for track in tracks:
            person = self._people.get(track.track_id)
            if person is None:
                self._people[track.track_id] = _Person(np.asarray(track.xyxy, np.float32), t)
            else:
                person.xyxy, person.last_seen = np.asarray(track.xyxy, np.float32), t
        for pose in poses:
            person = self._people.setdefault(pose.track_id, _Person(np.asarray(pose.xyxy, np.float32), t))
            person.distance = estimate_distance(pose, frame, cfg.camera, cfg.person_height_m)
            self._faces.update(pose.track_id, pose.face, t)
        for window, pred in zip(windows, predictions):
            person = self._people.get(pred.track_id)
            if person is None or pred.track_id != window.track_id:
                raise RuntimeError(f"recognizer prediction for track {pred.track_id} does not match window of track {window.track_id}")
            person.prediction = pred
            if pred.confidence >= cfg.confidence_threshold:
                person.confident_label = pred.label
        for tid in [tid for tid, p in self._people.items() if t - p.last_seen > cfg.forget_s]:
            del self._people[tid]
            self._faces.forget(tid)
            self._windows.forget(tid)

    def _people_in_view(self, t: float) -> tuple[PersonState, ...]:
        keep = self.config.keep_lost_s
        return tuple(
            PersonState(
                track_id=tid,
                prediction=p.prediction,
                confident_label=p.confident_label,
                face_present=self._faces.present(tid),
                distance=p.distance,
                xyxy=p.xyxy.copy(),
                last_seen=p.last_seen,
                face_score=self._faces.score(tid),
            )
            for tid, p in sorted(self._people.items())
            if t - p.last_seen <= keep
        )
