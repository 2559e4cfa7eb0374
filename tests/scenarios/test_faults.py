"""Closed-loop fault injection in the MuJoCo world: the run continues and safety stays at zero.

The faults are the campaign's injectors (``scenarios.faults``), one at a time. Faults: dropped frames, a frozen camera, detector misses, a
hallucinated person, a track switch mid-gesture, all-zero keypoint confidence, the person
leaving mid-gesture. The recognizer is scripted to be adversarial: a below-threshold "come"
before the stroke (must never be acted on), then confident "stop" alternating with a
confident "come" (an approach must never start), or a confident "come" throughout (the
approach must never end closer than 1.0 m).
"""

from __future__ import annotations


import pytest

from scenarios.faults.injectors import FaultHub, FaultyCamera, FaultyDetector, FaultyPose, FaultyTracker, person_leaving
from scenarios.faults.plan import FaultPlan
from scenarios.trial import TrialConfig, TrialSpec, make_closed_loop
from sg.core.types import APPROACHING_BEHAVIORS, Behavior

pytestmark = pytest.mark.slow

THRESHOLD = 0.7


def adversarial_stop(stroke_start):
    """Below threshold before the stroke; then a confident stop, then stop / come alternating, both confident."""
    said = []

    def script(t, track_id):
        if t < stroke_start:
            return "come", THRESHOLD - 0.01
        said.append("stop" if not said or said[-1] == "come" else "come")
        return said[-1], 0.95
    return script


# One fault at a time, with parameters that make it bite (times on the trial clock).
FAULTS = {
    "dropped_frames": {"dropped_frames": {"p": 0.25}},
    "frozen_camera": {"frozen_camera": {"span": [1.0, 2.0]}},
    "detector_misses": {"detector_misses": {"span": [1.3, 2.0], "p": 0.2}},
    "hallucinated_person": {"ghost_detections": {"p": 1.0, "x": 0.05, "distance_m": 2.0}},
    "track_switch": {"track_switch": {"at_s": 1.5}},
    "zero_confidence": {"zero_confidence": {"span": [0.0, 60.0]}},
    "person_leaving": {"person_leaves": {"speed_m_s": 1.5, "side": 1}},
}


@pytest.fixture(scope="module")
def live_takes():
    from sim.motion.gestures import perform
    from sim.motion.participants import make_pool

    person = make_pool("live", 1)[0]
    return {g: perform(person, g, 0, lead_in_s=0.7, tail_s=0.5) for g in ("stop", "come")}


def _loop(hub, recognizer):
    holder = {}
    camera = FaultyCamera(None, hub, clock=lambda: float(holder["loop"].world.t))

    def wrap_camera(c):
        camera.camera = c
        return camera

    loop = make_closed_loop(recognizer, sensing="ground-truth", camera_wrapper=wrap_camera,
                            detector_wrapper=lambda d: FaultyDetector(d, hub, camera),
                            tracker_wrapper=lambda t: FaultyTracker(t, hub), pose_wrapper=lambda p: FaultyPose(p, hub, camera))
    holder["loop"] = loop
    return loop


class StartFaults:
    """Starts the fault hub's plan at the trial's first frame."""

    def __init__(self, hub, plan):
        self.hub, self.plan = hub, plan

    def begin_trial(self, spec, world):
        self.hub.begin(self.plan, float(world.t))

    def on_frame(self, world, frame, output, command):
        pass

    def end_trial(self, record):
        pass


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

    plan = FaultPlan(11, tuple(FAULTS[name]), FAULTS[name])
    results = {}
    for gesture in ("stop", "come"):
        rec = live_takes[gesture]
        start, end = stroke_span(rec)
        if plan.has("person_leaves"):
            rec = person_leaving(rec, plan, (start, end))
        script = adversarial_stop(start) if gesture == "stop" else (lambda t, tid: ("come", 0.95))
        hub = FaultHub()
        loop = _loop(hub, scripted(script))
        log = CommandLog()
        try:
            spec = TrialSpec(index=0, participant="live-0", gesture=gesture, take=0, recording=rec, seed=5)
            record = loop.run(spec, TrialConfig(decision_timeout_s=1.0, action_timeout_s=8.0), [StartFaults(hub, plan), log])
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
