"""The trial on a kinematic world with the real G1 backend: termination, completion, scoring, the lead-in."""

import numpy as np
import pytest

from scenarios.trial import (TrialConfig, TrialSpec, gesture_end, gesture_onset, lead_in, placement, run_trial,
                             stroke_span)
from sg.control.conservative import ConservativeParams, ConservativePolicy
from sg.perception.stack import PerceptionStack
from sg.perception.tracking import BotSortTracker
from sg.runtime.loop import GreeterLoop
from sim.motion.recording import Recording


def recording(label, seconds=3.0, stroke=(1.0, 2.0), segments=None):
    meta = {"segments": segments} if segments else {}
    return Recording(joints=np.zeros((int(30 * seconds), 133, 3), np.float32), fps=30.0, label=label,
                     participant="live-0", phases=np.array([stroke], np.float32), meta=meta)


def run(world, recognizer, gesture, config=TrialConfig(), distance=2.2, observers=(), params=ConservativeParams(),
        rec=None):
    stack = PerceptionStack(world.detector, BotSortTracker(), world.pose_estimator, recognizer)
    loop = GreeterLoop(world.camera, stack, ConservativePolicy(params), world.robot, clock=lambda: world.t)
    spec = TrialSpec(index=4, participant="live-0", gesture=gesture, take=1, recording=rec or recording(gesture),
                     seed=11, distance_m=distance)
    return run_trial(world, loop, spec, config, observers=observers, sensing="ground-truth")


def test_wave_trial_acts_once_and_ends_after_the_behaviour(kinematic_world, scripted):
    world = kinematic_world()
    rec = run(world, scripted(lambda t, tid: ("wave", 0.95) if t > 1.2 else ("idle", 0.5)), "wave")
    assert rec.success and rec.first_action == "wave_back" and rec.recognized == "wave"
    assert [c.behavior.value for c in world.robot.executed] == ["wave_back"]
    assert 0.2 < rec.time_to_action_s < 1.0 and not rec.acted_in_lead_in and rec.failure == ""
    # ends shortly after the 4 s wave, not at the action timeout
    assert rec.duration_s < 1.0 + rec.time_to_action_s + 4.0 + 0.6
    assert rec.min_distance_m == pytest.approx(2.2) and not rec.closer_than_social


def test_come_trial_approaches_on_its_own_estimate_and_stops_short_of_the_person(kinematic_world, scripted):
    world = kinematic_world()
    rec = run(world, scripted(lambda t, tid: ("come", 0.9)), "come")
    assert rec.first_action == "approach" and rec.action_completed and rec.success
    # the robot stops where its own (here exact) distance reads 1.1 m, not at a ground-truth goal
    assert 1.0 <= rec.min_distance_m < 1.2 and not rec.closer_than_social


def test_below_threshold_never_acts_and_names_the_cause(kinematic_world, scripted):
    world = kinematic_world()
    config = TrialConfig(decision_timeout_s=1.0)
    rec = run(world, scripted(lambda t, tid: ("come", 0.69)), "come", config)
    assert world.robot.executed == [] and not rec.success and rec.first_action == ""
    assert rec.recognized == "come" and rec.mean_confidence == pytest.approx(0.69, abs=1e-5)
    assert rec.failure == "below_threshold"
    assert rec.duration_s == pytest.approx(3.0, abs=0.05)   # max(stroke end + 1 s, recording length)


def test_dropped_frames_are_counted_and_the_trial_continues(kinematic_world, scripted):
    world = kinematic_world(drop_every=3)
    rec = run(world, scripted(lambda t, tid: ("stop", 0.9)), "stop")
    assert rec.dropped_frames > 0 and rec.error == ""
    assert rec.first_action == "halt" and rec.success and not rec.stop_approach


def test_recognition_is_observed_to_the_end_of_the_gesture_after_the_robot_acted(kinematic_world, scripted):
    # stop is acted on at once, but the stroke's later windows are what recognition is scored on
    world = kinematic_world()
    rec = run(world, scripted(lambda t, tid: ("stop", 0.9) if t < 1.4 else ("wave", 0.6)), "stop")
    assert rec.first_action == "halt" and rec.success
    assert rec.recognized == "wave" and not rec.recognition_correct
    assert rec.n_windows >= 3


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


def test_spans_placement_and_lead_in():
    assert stroke_span(recording("wave", stroke=(0.5, 1.5))) == (0.5, 1.5)
    seg = {"onset": [0.8, 1.0], "stroke": [1.0, 1.6], "hold": [1.6, 2.0], "retraction": [2.0, 2.4]}
    rec = recording("wave", segments=seg)
    assert gesture_onset(rec) == 0.8 and gesture_end(rec) == 2.4
    assert gesture_onset(recording("wave")) == 1.0 and gesture_end(recording("wave")) == 2.0
    spec = TrialSpec(0, "p", "wave", 0, recording("wave"), seed=5)
    d = placement(spec, TrialConfig())
    assert 2.0 <= d <= 2.5 and d == placement(spec, TrialConfig())
    draws = [lead_in(s, TrialConfig()) for s in range(200)]
    assert 0.5 <= min(draws) and max(draws) <= 3.0 and max(draws) - min(draws) > 2.0
    with pytest.raises(ValueError, match="distance_range_m"):
        TrialConfig(distance_range_m=(0.5, 2.0))
    with pytest.raises(ValueError, match="lead_in_range_s"):
        TrialConfig(lead_in_range_s=(2.0, 1.0))


def test_a_facing_lead_in_idle_is_not_answered_with_the_engage_dwell(kinematic_world, scripted):
    # a facing participant idles confidently for 2.5 s, then waves: the robot must wait for the gesture
    script = lambda t, tid: ("idle", 0.95) if t < 2.6 else ("wave", 0.95)  # noqa: E731
    rec_ = recording("wave", seconds=5.0, stroke=(2.5, 3.5))
    world = kinematic_world()
    rec = run(world, scripted(script), "wave", rec=rec_)
    assert [c.behavior.value for c in world.robot.executed] == ["wave_back"] and rec.success
    # the paper's rule (no dwell) walks up to the idling person before the gesture comes
    paper = kinematic_world()
    rec = run(paper, scripted(script), "wave", params=ConservativeParams(engage_dwell_s=0.0), rec=rec_)
    assert paper.robot.executed[0].behavior.value == "approach"
    assert not rec.success and rec.acted_in_lead_in and rec.failure == "acted_in_lead_in"
    assert rec.time_to_action_s < 0


def test_the_trial_reaches_the_loop_only_through_the_sensors(kinematic_world, scripted):
    # changing the label and the phases of the recording, and nothing else, changes nothing the robot does
    script = lambda t, tid: ("idle", 0.95) if t < 1.3 else ("come", 0.9)  # noqa: E731
    behaviour = []
    for label, stroke in (("come", (1.0, 2.0)), ("stop", (0.2, 0.6)), ("idle", (2.0, 2.9))):
        world = kinematic_world()
        run(world, scripted(script), label, rec=recording(label, stroke=stroke), config=TrialConfig(max_duration_s=10.0))
        behaviour.append([(round(c.t, 4), c.behavior.value) for c in world.robot.executed])
    assert behaviour[0] and behaviour[0] == behaviour[1] == behaviour[2]


def test_the_harness_chooses_its_backends_by_configuration(yolo_path, checkpoint):
    """Any registered backend can stand in for a simulated one: here YOLO11n on ONNX on the rendered frames."""
    from dataclasses import replace

    pytest.importorskip("onnxruntime")
    from scenarios.trial import make_closed_loop
    from sg.hardware.onnx_detector import OnnxDetector
    from sg.runtime.backends import load_recognizer
    from sim.backends import SIM_BACKENDS

    backends = replace(SIM_BACKENDS, detector="yolo11n-onnx", det_model=str(yolo_path), providers=("CPUExecutionProvider",))
    closed = make_closed_loop(load_recognizer(checkpoint), sensing="ground-truth", backends=backends)
    try:
        assert isinstance(closed.loop.perception.detector, OnnxDetector)
        closed.loop.reset(0.0)
        closed.world.step()
        step = closed.loop.step()
        assert step.frame is not None and step.output is not None
    finally:
        closed.close()
