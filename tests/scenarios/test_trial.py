"""The trial loop on a kinematic world: termination, completion, scoring, dropped frames."""

import math

import numpy as np
import pytest

from policies.conservative import ConservativePolicy
from scenarios.trial import TrialConfig, TrialSpec, placement, run_trial, stroke_span
from sg.perception.stack import PerceptionStack
from sg.perception.tracking import BotSortTracker
from sim.motion.recording import Recording


def recording(label, seconds=3.0, stroke=(1.0, 2.0)):
    return Recording(joints=np.zeros((int(30 * seconds), 133, 3), np.float32), fps=30.0, label=label,
                     participant="live-0", phases=np.array([stroke], np.float32))


def run(world, recognizer, gesture, config=TrialConfig(), distance=2.2, observers=()):
    stack = PerceptionStack(world.detector, BotSortTracker(), world.pose_estimator, recognizer)
    spec = TrialSpec(index=4, participant="live-0", gesture=gesture, take=1, recording=recording(gesture),
                     seed=11, distance_m=distance)
    return run_trial(world, stack, ConservativePolicy(), spec, config, observers=observers, sensing="ground-truth")


def test_wave_trial_acts_once_and_ends_after_the_behaviour(kinematic_world, scripted):
    world = kinematic_world()
    rec = run(world, scripted(lambda t, tid: ("wave", 0.95) if t > 1.2 else ("idle", 0.5)), "wave")
    assert rec.success and rec.first_action == "wave_back" and rec.recognized == "wave"
    assert [c.behavior.value for c in world.robot.executed] == ["wave_back"]
    assert 0.2 < rec.time_to_action_s < 1.0
    # ends shortly after the 1 s arm behaviour, not at the decision timeout
    assert rec.duration_s < 1.2 + rec.time_to_action_s + 1.0 + 0.5
    assert rec.min_distance_m == pytest.approx(2.2) and not rec.closer_than_social


def test_come_trial_approach_completes_at_social_distance(kinematic_world, scripted):
    world = kinematic_world()
    rec = run(world, scripted(lambda t, tid: ("come", 0.9)), "come")
    assert rec.first_action == "approach" and rec.action_completed and rec.success
    assert rec.min_distance_m >= 1.0 and rec.min_distance_m == pytest.approx(1.0, abs=0.02)


def test_below_threshold_never_acts_and_times_out(kinematic_world, scripted):
    world = kinematic_world()
    config = TrialConfig(decision_timeout_s=1.0)
    rec = run(world, scripted(lambda t, tid: ("come", 0.69)), "come", config)
    assert world.robot.executed == [] and not rec.success and rec.first_action == ""
    assert rec.recognized == "come" and rec.mean_confidence == pytest.approx(0.69, abs=1e-5)
    assert rec.duration_s == pytest.approx(3.0, abs=0.05)   # max(stroke end + 1 s, recording length)


def test_dropped_frames_are_counted_and_the_trial_continues(kinematic_world, scripted):
    world = kinematic_world(drop_every=3)
    rec = run(world, scripted(lambda t, tid: ("stop", 0.9)), "stop")
    assert rec.dropped_frames > 0 and rec.error == ""
    assert rec.first_action == "halt" and rec.success and not rec.stop_approach


def test_observers_see_every_frame(kinematic_world, scripted):
    seen = {"begin": 0, "frames": 0, "end": None}

    class Probe:
        def begin_trial(self, spec, world):
            seen["begin"] += 1

        def on_frame(self, world, frame, output, command):
            seen["frames"] += 1

        def end_trial(self, record):
            seen["end"] = record

    world = kinematic_world()
    rec = run(world, scripted(lambda t, tid: ("idle", 0.5)), "idle", TrialConfig(decision_timeout_s=0.5),
              observers=[Probe()])
    assert seen["begin"] == 1 and seen["end"] is rec
    assert seen["frames"] == round(rec.duration_s * 30)


def test_stroke_span_and_placement():
    assert stroke_span(recording("wave", stroke=(0.5, 1.5))) == (0.5, 1.5)
    spec = TrialSpec(0, "p", "wave", 0, recording("wave"), seed=5)
    d = placement(spec, TrialConfig())
    assert 2.0 <= d <= 2.5 and d == placement(spec, TrialConfig())
    with pytest.raises(ValueError, match="distance_range_m"):
        TrialConfig(distance_range_m=(0.5, 2.0))


def test_lead_in_idle_is_not_answered_before_the_gesture_onset(kinematic_world, scripted):
    # a facing participant idling confidently before the stroke: armed at onset, the robot waits for the gesture
    world = kinematic_world()
    rec = run(world, scripted(lambda t, tid: ("idle", 0.95) if t < 1.3 else ("wave", 0.95)), "wave")
    assert [c.behavior.value for c in world.robot.executed] == ["wave_back"] and rec.success
    unarmed = kinematic_world()
    rec = run(unarmed, scripted(lambda t, tid: ("idle", 0.95) if t < 1.3 else ("wave", 0.95)), "wave",
              TrialConfig(arm_at_onset=False))
    assert unarmed.robot.executed[0].behavior.value == "approach" and not rec.success
