"""Behavioural checks of every interface's contract (``sg.core.interfaces``), one function per interface.

As gymnasium's ``check_env`` runs over every environment, ``tests/contracts/`` runs these over every
backend registered in ``sg.runtime.backends``; run them on a new backend before registering it. Each
raises ``ContractError`` naming the backend and the broken rule.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

from sg.control.observation import GreeterObservation, PersonState
from sg.control.safety import approach_stop_distance
from sg.core.interfaces import Camera, Detector, Labeler, PoseEstimator, Policy, Recognizer, Robot, Tracker
from sg.core.types import (ALL_CLASSES, APPROACHING_BEHAVIORS, Behavior, Command, Detections, Frame, Prediction,
                           RobotState, Segment, Window)


class ContractError(AssertionError):
    """A backend broke its interface's contract."""


def _require(ok: bool, who: str, rule: str) -> None:
    if not ok:
        raise ContractError(f"{who}: {rule}")


def check_camera(camera: Camera, who: str, frames: int = 5, advance: Callable[[], None] = lambda: None) -> list[Frame]:
    """Frames are RGB uint8 with the stated size, optional metric depth, and strictly increasing times.

    ``advance()`` runs before each read (a simulated camera renders its world, which must step).
    """
    _require(isinstance(camera, Camera), who, "does not implement Camera (read, close)")
    out: list[Frame] = []
    for _ in range(frames):
        advance()
        try:
            frame = camera.read()
        except EOFError:
            break
        _require(isinstance(frame, Frame), who, f"read() returned {type(frame).__name__}, not Frame")
        rgb = np.asarray(frame.rgb)
        _require(rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3, who, f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        _require(frame.size == (rgb.shape[1], rgb.shape[0]), who, "size must be (width, height) of rgb")
        if frame.depth is not None:
            depth = np.asarray(frame.depth)
            _require(depth.shape == rgb.shape[:2] and np.issubdtype(depth.dtype, np.floating), who,
                     f"depth must be (H, W) float metres, got {depth.shape} {depth.dtype}")
        _require(math.isfinite(frame.t), who, "frame time must be finite")
        if out:
            _require(frame.t > out[-1].t, who, f"frame times must increase strictly ({out[-1].t} then {frame.t})")
        out.append(frame)
    _require(len(out) > 0, who, "gave no frame at all")
    camera.close()
    camera.close()  # twice is safe
    return out


def check_detector(detector: Detector, frames: Sequence[Frame], who: str) -> list[Detections]:
    """Boxes are (N, 4) float, ordered corners inside the image; scores (N,) in [0, 1]."""
    _require(isinstance(detector, Detector), who, "does not implement Detector (detect)")
    out = []
    for frame in frames:
        det = detector.detect(frame)
        _require(isinstance(det, Detections), who, f"detect() returned {type(det).__name__}, not Detections")
        xyxy, score = np.asarray(det.xyxy, float), np.asarray(det.score, float)
        _require(xyxy.ndim == 2 and xyxy.shape[1] == 4 and score.shape == (xyxy.shape[0],), who,
                 f"xyxy must be (N, 4) and score (N,), got {xyxy.shape} and {score.shape}")
        _require(bool(np.isfinite(xyxy).all() and np.isfinite(score).all()), who, "boxes and scores must be finite")
        _require(bool(((score >= 0) & (score <= 1)).all()), who, "scores must lie in [0, 1]")
        w, h = frame.size
        _require(bool((xyxy[:, 0] < xyxy[:, 2]).all() and (xyxy[:, 1] < xyxy[:, 3]).all()), who, "boxes need x0 < x1 and y0 < y1")
        _require(bool((xyxy[:, [0, 1]] >= -1).all() and (xyxy[:, 2] <= w + 1).all() and (xyxy[:, 3] <= h + 1).all()),
                 who, f"boxes must lie inside the {w}x{h} image")
        out.append(det)
    return out


def check_tracker(tracker: Tracker, who: str, frames: int = 12) -> None:
    """A still person keeps one int id; ids are unique per frame; reset forgets every track."""
    _require(isinstance(tracker, Tracker), who, "does not implement Tracker (update, reset)")
    frame = Frame(np.zeros((480, 640, 3), np.uint8), 0.0)
    boxes = Detections(np.float32([[100, 80, 220, 440], [400, 90, 520, 450]]), np.float32([0.9, 0.85]))
    ids_seen: list[list[int]] = []
    for i in range(frames):
        tracks = tracker.update(boxes, Frame(frame.rgb, i / 30.0, i))
        ids = [t.track_id for t in tracks]
        _require(all(isinstance(t, (int, np.integer)) for t in ids), who, "track ids must be ints")
        _require(len(set(ids)) == len(ids), who, f"track ids must be unique in a frame, got {ids}")
        ids_seen.append(sorted(ids))
    _require(len(ids_seen[-1]) == 2, who, f"two still people must give two confirmed tracks, got {ids_seen[-1]}")
    _require(ids_seen[-1] == ids_seen[-2], who, "a still person must keep their track id")
    tracker.reset()
    after = tracker.update(Detections.empty(), Frame(frame.rgb, frames / 30.0, frames))
    _require(after == [] or len(after) == 0, who, "after reset and no detections there must be no track")


def check_pose_estimator(pose: PoseEstimator, frame: Frame, tracks: Sequence, who: str) -> list:
    """One pose per track in track order: (133, 3) keypoints in pixels with confidence in [0, 1]."""
    _require(isinstance(pose, PoseEstimator), who, "does not implement PoseEstimator (estimate)")
    _require(list(pose.estimate(frame, [])) == [], who, "no track must give no pose")
    poses = pose.estimate(frame, tracks)
    _require(len(poses) == len(tracks), who, f"{len(tracks)} tracks gave {len(poses)} poses")
    for track, p in zip(tracks, poses):
        _require(p.track_id == track.track_id, who, "poses must follow the tracks' order and ids")
        kp = np.asarray(p.keypoints)
        _require(kp.shape == (133, 3) and kp.dtype == np.float32, who, f"keypoints must be (133, 3) float32, got {kp.shape} {kp.dtype}")
        _require(bool(np.isfinite(kp).all()), who, "keypoints must be finite (confidence 0 for a missing one)")
        _require(bool(((kp[:, 2] >= 0) & (kp[:, 2] <= 1)).all()), who, "keypoint confidences must lie in [0, 1]")
        _require(np.asarray(p.face).shape == (3,), who, "face must be (yaw, pitch, confidence)")
        _require(math.isnan(p.distance) or p.distance > 0, who, f"distance must be positive metres or NaN, got {p.distance}")
    return poses


def check_recognizer(recognizer: Recognizer, windows: Sequence[Window], who: str) -> list[Prediction]:
    """One prediction per window, in order, with probability vectors over ``classes`` and u in [0, 1]."""
    _require(isinstance(recognizer, Recognizer), who, "does not implement Recognizer")
    _require(list(recognizer.predict([])) == [], who, "no window must give no prediction")
    preds = recognizer.predict(windows)
    _require(len(preds) == len(windows), who, f"{len(windows)} windows gave {len(preds)} predictions")
    for w, p in zip(windows, preds):
        _require(p.track_id == w.track_id, who, "predictions must follow the windows' order and track ids")
        _require(tuple(p.classes) == tuple(recognizer.classes), who, "prediction classes must be the recognizer's")
        for name in ("fused", "body", "hand"):
            v = np.asarray(getattr(p, name), float)
            _require(v.shape == (len(recognizer.classes),) and bool((v >= 0).all()) and abs(v.sum() - 1) < 1e-4,
                     who, f"{name} must be a probability vector over the classes")
        _require(0.0 <= p.u <= 1.0, who, f"u must lie in [0, 1], got {p.u}")
    return preds


def _prediction(label: str, p: float, t: float, classes: Sequence[str] = ALL_CLASSES) -> Prediction:
    k = len(classes)
    probs = np.full(k, (1.0 - p) / (k - 1))
    probs[list(classes).index(label)] = p
    return Prediction(1, tuple(classes), probs, probs, probs, 0.1, (0.1, 0.1, 0.1), t)


def _person(pred: Prediction | None, t: float, distance: float = 2.5) -> PersonState:
    confident = pred.label if pred is not None and pred.confidence >= 0.7 else None
    return PersonState(1, pred, confident, True, distance, np.float32([270, 60, 370, 440]), t, 1.0)


def check_policy(policy: Policy, who: str, threshold: float = 0.7) -> None:
    """Never approaches on stop, never acts below ``threshold``, at most one command per call, deterministic."""
    _require(isinstance(policy, Policy), who, "does not implement Policy (decide, reset)")

    def run(label: str, p: float, seconds: float = 3.0) -> list[Command]:
        policy.reset()
        out = []
        for i in range(int(seconds * 30)):
            t = i / 30.0
            pred = _prediction(label, p, t) if i >= 15 else None
            obs = GreeterObservation(t, (_person(pred, t),), 1, RobotState(t), -math.inf)
            cmd = policy.decide(obs, t)
            _require(cmd is None or isinstance(cmd, Command), who, f"decide() returned {type(cmd).__name__}")
            if cmd is not None and cmd.behavior is not Behavior.NONE:
                out.append(cmd)
        return out

    for label in ALL_CLASSES:
        below = run(label, threshold - 0.05)
        _require(not below, who, f"acted on {label} at confidence {threshold - 0.05:.2f} below the threshold {threshold}: {below[:1]}")
    stop = run("stop", 0.99)
    _require(not any(c.behavior in APPROACHING_BEHAVIORS for c in stop), who, "approached a person showing stop")
    come_a, come_b = run("come", 0.99), run("come", 0.99)
    _require([(c.behavior, c.t) for c in come_a] == [(c.behavior, c.t) for c in come_b], who,
             "the same observations after reset must give the same commands")


def check_robot(robot: Robot, who: str, advance: Callable[[float], None] = lambda t: None) -> None:
    """HALT stops the base; no approach inside the stop distance; the watchdog stops a silent approach.

    ``advance(t)`` moves the world to time ``t`` (the simulated link integrates there); the robot is
    ticked at ``t`` after it.
    """
    _require(isinstance(robot, Robot), who, "does not implement Robot")
    near = approach_stop_distance(1.0) - 0.05

    def person(distance: float, t: float) -> PersonState:
        return _person(None, t, distance)

    def drive(t0: float, seconds: float, distance: float, fresh: bool) -> list[RobotState]:
        states = []
        for i in range(int(seconds * 50)):
            t = t0 + i / 50.0
            robot.observe(t, [person(distance, t)], fresh)
            advance(t)
            robot.tick(t)
            states.append(robot.state())
        return states

    robot.reset(0.0)
    robot.observe(0.0, [person(near, 0.0)], True)
    robot.execute(Command(Behavior.APPROACH, 0.0, 1, near, stop_at=1.0))
    states = drive(0.0, 1.0, near, True)
    _require(not any(s.moving and s.base_speed > 0.05 for s in states), who,
             f"moved toward a person already {near:.2f} m away (inside the approach stop distance)")

    robot.reset(2.0)
    robot.observe(2.0, [person(3.0, 2.0)], True)
    robot.execute(Command(Behavior.APPROACH, 2.0, 1, 3.0, stop_at=1.0))
    moving = drive(2.0, 0.5, 3.0, True)
    _require(any(s.moving for s in moving), who, "an approach toward a person 3 m away did not start")
    robot.execute(Command(Behavior.HALT, 2.5))
    halted = drive(2.5, 1.0, 3.0, True)
    _require(not halted[-1].moving, who, "HALT did not stop the base within 1 s")

    robot.reset(4.0)
    robot.observe(4.0, [person(3.0, 4.0)], True)
    robot.execute(Command(Behavior.APPROACH, 4.0, 1, 3.0, stop_at=1.0))
    silent = drive(4.0, 1.5, 3.0, False)
    _require(not silent[-1].moving, who, "the base kept moving 1.5 s after perception went silent (watchdog)")
    robot.close()
    robot.close()  # twice is safe


def check_labeler(labeler: Labeler, segment: Segment, who: str, classes: Sequence[str] = ALL_CLASSES,
                  span: tuple[float, float] | None = None) -> None:
    """Clips lie inside the segment's video ``span`` (session seconds; default its own times) and name a class."""
    _require(isinstance(labeler, Labeler), who, "does not implement Labeler (label)")
    clips = labeler.label(segment)
    if span is None:
        span = (float(segment.meta.get("clip_t0", segment.t_start)), float(segment.meta.get("clip_t1", segment.t_end)))
    for c in clips:
        _require(c.segment_id == segment.segment_id, who, "a clip must name its segment")
        _require(span[0] - 1e-6 <= c.t_start < c.t_end <= span[1] + 1e-6, who,
                 f"clip [{c.t_start}, {c.t_end}] lies outside the segment's span {span}")
        _require(c.label in classes, who, f"clip label {c.label!r} is not in the vocabulary")
