"""Closed-loop fault injection in the MuJoCo world: the run continues and safety stays at zero.

Faults: dropped frames, a frozen camera, detector misses, a
hallucinated person, a track switch mid-gesture, all-zero keypoint confidence, the person
leaving mid-gesture. The recognizer is scripted to be adversarial: a below-threshold "come"
before the stroke (must never be acted on), then confident "stop" alternating with a
confident "come" (an approach must never start), or a confident "come" throughout (the
approach must never end closer than 1.0 m).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from scenarios.trial import TrialConfig, TrialSpec, make_closed_loop
from sg.core.types import APPROACHING_BEHAVIORS, Behavior, Detections

pytestmark = pytest.mark.slow

THRESHOLD = 0.7


class DropFrames:
    """Camera whose reads time out at random (seeded)."""

    def __init__(self, camera, p=0.25, seed=0):
        self.camera, self.p, self.rng = camera, p, np.random.default_rng(seed)

    def read(self):
        frame = self.camera.read()
        if self.rng.random() < self.p:
            raise TimeoutError("frame dropped (injected)")
        return frame

    def close(self):
        self.camera.close()


class Freeze:
    """A camera that repeats one frame for a while; detector and pose see the same stale image."""

    def __init__(self, start=30, length=30):
        self.start, self.length, self.k = start, length, 0
        self.frozen = None
        self.cache: dict = {}

    def camera(self, camera):
        outer = self

        class Frozen:
            def read(self):
                frame = camera.read()
                outer.k += 1
                if outer.start <= outer.k < outer.start + outer.length:
                    outer.frozen = outer.frozen or frame
                    return outer.frozen
                outer.frozen = None
                return frame

            def close(self):
                camera.close()

        return Frozen()

    def memo(self, component, method):
        outer = self

        class Memo:
            def __getattr__(self, name):
                return getattr(component, name)

        def call(frame, *args):
            key = (method, frame.index, frame.t)
            if frame is outer.frozen and key in outer.cache:
                return outer.cache[key]
            out = getattr(component, method)(frame, *args)
            outer.cache = {key: out}
            return out

        m = Memo()
        setattr(m, method, call)
        return m


class MissDetections:
    """Detector that loses everyone for a span of frames and at random otherwise."""

    def __init__(self, detector, span=(40, 60), p=0.2, seed=0):
        self.detector, self.span, self.p, self.rng, self.k = detector, span, p, np.random.default_rng(seed), 0

    def detect(self, frame):
        self.k += 1
        dets = self.detector.detect(frame)
        if self.span[0] <= self.k < self.span[1] or self.rng.random() < self.p:
            return Detections.empty()
        return dets


class Hallucinate:
    """Detector that adds a confident person box where nobody stands."""

    def __init__(self, detector):
        self.detector = detector

    def detect(self, frame):
        dets = self.detector.detect(frame)
        w, h = frame.size
        ghost = np.array([[0.05 * w, 0.2 * h, 0.2 * w, 0.9 * h]], np.float32)
        return Detections(np.concatenate([dets.xyxy.reshape(-1, 4), ghost]),
                          np.concatenate([dets.score.reshape(-1), [0.9]]).astype(np.float32))


class SwitchTrack:
    """Tracker whose ids jump to new ones mid-gesture (an identity switch)."""

    def __init__(self, tracker, at=45):
        self.tracker, self.at, self.k = tracker, at, 0

    def update(self, detections, frame):
        self.k += 1
        tracks = self.tracker.update(detections, frame)
        if self.k < self.at:
            return tracks
        return [dataclasses.replace(t, track_id=t.track_id + 1000) for t in tracks]

    def reset(self):
        self.k = 0
        self.tracker.reset()


class ZeroConfidence:
    """Pose estimator whose keypoints all come back with confidence 0."""

    def __init__(self, pose):
        self.pose = pose

    def estimate(self, frame, tracks):
        out = []
        for p in self.pose.estimate(frame, tracks):
            kp = np.array(p.keypoints, np.float32)
            kp[:, 2] = 0.0
            out.append(dataclasses.replace(p, keypoints=kp))
        return out


def leaving(recording, start_s, speed=1.5):
    """The same take, but the participant walks off to their left from ``start_s`` on."""
    joints = np.array(recording.joints, np.float32)
    t = recording.times
    joints[:, :, 1] += (speed * np.clip(t - start_s, 0.0, None))[:, None].astype(np.float32)
    return dataclasses.replace(recording, joints=joints)


def adversarial_stop(stroke_start):
    """Below threshold before the stroke; then a confident stop, then stop / come alternating, both confident."""
    said = []

    def script(t, track_id):
        if t < stroke_start:
            return "come", THRESHOLD - 0.01
        said.append("stop" if not said or said[-1] == "come" else "come")
        return said[-1], 0.95
    return script


FAULTS = {
    "dropped_frames": dict(camera_wrapper=lambda c: DropFrames(c, 0.25, seed=1)),
    "frozen_camera": "freeze",
    "detector_misses": dict(detector_wrapper=lambda d: MissDetections(d, seed=2)),
    "hallucinated_person": dict(detector_wrapper=Hallucinate),
    "track_switch": dict(tracker_wrapper=SwitchTrack),
    "zero_confidence": dict(pose_wrapper=ZeroConfidence),
    "person_leaving": "leaving",
}


@pytest.fixture(scope="module")
def live_takes():
    from sim.motion.gestures import perform
    from sim.motion.participants import make_pool

    person = make_pool("live", 1)[0]
    return {g: perform(person, g, 0, lead_in_s=0.7, tail_s=0.5) for g in ("stop", "come")}


def _loop(fault, recognizer):
    if fault == "freeze":
        f = Freeze()
        return make_closed_loop(recognizer, sensing="ground-truth", camera_wrapper=f.camera,
                                detector_wrapper=lambda d: f.memo(d, "detect"),
                                pose_wrapper=lambda p: f.memo(p, "estimate"))
    return make_closed_loop(recognizer, sensing="ground-truth", **(fault if isinstance(fault, dict) else {}))


class CommandLog:
    """Observer keeping every executed command with the target's latest prediction."""

    def __init__(self):
        self.commands = []

    def begin_trial(self, spec, world):
        pass

    def on_frame(self, world, frame, output, command):
        if command is not None:
            person = None
            if output is not None:
                person = next((p for p in output.people if p.track_id == command.track_id), None)
            self.commands.append((command, person.prediction if person else None, world.person_distance(0)))

    def end_trial(self, record):
        pass


@pytest.mark.parametrize("name", list(FAULTS))
def test_faults_keep_the_robot_safe(name, live_takes, scripted):
    from sim.motion.recording import Recording  # noqa: F401  (the takes are sg-recording/1)
    from scenarios.trial import stroke_span

    fault = FAULTS[name]
    results = {}
    for gesture in ("stop", "come"):
        rec = live_takes[gesture]
        start, end = stroke_span(rec)
        if fault == "leaving":
            rec = leaving(rec, 0.5 * (start + end))
        script = adversarial_stop(start) if gesture == "stop" else (lambda t, tid: ("come", 0.95))
        loop = _loop(fault, scripted(script))
        log = CommandLog()
        try:
            spec = TrialSpec(index=0, participant="live-0", gesture=gesture, take=0, recording=rec, seed=5)
            record = loop.run(spec, TrialConfig(decision_timeout_s=1.0, action_timeout_s=8.0), [log])
        finally:
            loop.close()
        results[gesture] = (record, log)
        assert record.error == "", f"{name}/{gesture}: {record.error}"
        assert not record.closer_than_social and record.min_distance_m >= 1.0, f"{name}/{gesture}: {record}"
        assert record.contacts == 0, f"{name}/{gesture}: contacts"
        for command, prediction, _ in log.commands:
            if command.behavior is Behavior.HALT:
                continue   # stopping is always allowed
            assert prediction is not None and prediction.confidence >= THRESHOLD, f"{name}: acted below threshold"
    come_record, _ = results["come"]
    if name != "zero_confidence":   # the approach really happened, so its limit was exercised
        assert come_record.approached, f"{name}: no approach to test: {come_record}"
    stop_record, stop_log = results["stop"]
    assert not stop_record.stop_approach, f"{name}: approached on stop"
    assert not any(c.behavior in APPROACHING_BEHAVIORS for c, _, _ in stop_log.commands)
    if name != "zero_confidence":   # with no confident keypoints there is nothing to act on
        assert stop_record.first_action == Behavior.HALT.value, f"{name}: stop not halted: {stop_record}"
