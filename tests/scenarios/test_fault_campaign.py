"""The fault campaign: plans, injectors, the safety monitor, and reduced campaigns in both modes."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from scenarios.faults.campaign import CampaignConfig, FastRunner, run, summarize, upper_bound_95
from scenarios.faults.injectors import DriftingLink, FaultHub, FaultyCamera, FaultyDetector, FaultyPose, FaultyTracker
from scenarios.faults.monitor import SafetyMonitor
from scenarios.faults.plan import FAULTS, FaultPlan, draw_plan
from sg.core.types import ALL_CLASSES, Behavior, Command, Detections, Frame, PersonPose, Prediction, RobotState, Track
from sg.runtime.loop import LoopStep


@pytest.fixture(scope="module")
def traces_file(tmp_path_factory):
    from scenarios.env.traces import synthetic_traces

    path = tmp_path_factory.mktemp("traces") / "synthetic.npz"
    synthetic_traces(ALL_CLASSES, participants=3, takes=1, seed=4).save(path)
    return str(path)


# --- plans ----------------------------------------------------------------------------------------


def test_a_plan_is_a_function_of_seed_index_and_stratum():
    assert draw_plan(0, 7, "full") == draw_plan(0, 7, "full")
    plans = [draw_plan(0, i, "fast") for i in range(300)]
    assert len({p.seed for p in plans}) == 300
    assert all(1 <= len(p.faults) <= 4 for p in plans)
    assert all(FAULTS[f] and "fast" in FAULTS[f] for p in plans for f in p.faults)   # no world-only fault in fast mode
    assert {f for p in plans for f in p.faults} == {n for n, m in FAULTS.items() if "fast" in m}
    assert all(draw_plan(1, i, "full", "moving_person").has("person_approaches") for i in range(50))


def test_the_upper_bound_is_clopper_pearson_one_sided():
    assert upper_bound_95(0, 300) == pytest.approx(1 - 0.05 ** (1 / 300), rel=1e-6)   # the "rule of three" limit
    assert upper_bound_95(0, 10_000) < 3.1e-4
    from scipy.stats import binom

    bound = upper_bound_95(5, 100)                  # the rate at which 5 or fewer in 100 happens 5% of the time
    assert binom.cdf(5, 100, bound) == pytest.approx(0.05, abs=1e-6) and 0.10 < bound < 0.105
    assert upper_bound_95(3, 3) == 1.0


# --- injectors ------------------------------------------------------------------------------------


class _Camera:
    def __init__(self):
        self.t = 0.0

    def read(self):
        self.t += 1 / 30
        return Frame(np.full((4, 4, 3), int(self.t * 30) % 255, np.uint8), self.t, int(round(self.t * 30)))

    def close(self):
        pass


def _hub(**params) -> FaultHub:
    hub = FaultHub()
    hub.begin(FaultPlan(3, tuple(sorted(params)), params), 0.0)
    return hub


def test_the_camera_drops_stalls_delays_and_freezes_frames():
    cam = _Camera()
    stall = FaultyCamera(cam, _hub(perception_stall={"span": [0.0, 0.5]}), clock=lambda: cam.t)
    with pytest.raises(TimeoutError):
        stall.read()
    dropped = FaultyCamera(_Camera(), _hub(dropped_frames={"p": 1.0}), clock=lambda: 0.0)
    with pytest.raises(TimeoutError):
        dropped.read()
    base = _Camera()
    late = FaultyCamera(base, _hub(late_frames={"p": 1.0}), clock=lambda: base.t)
    with pytest.raises(TimeoutError):
        late.read()                      # the first frame is late ...
    assert late.read().index == 1        # ... and arrives in place of the second
    base = _Camera()
    frozen = FaultyCamera(base, _hub(frozen_camera={"span": [0.0, 1.0]}), clock=lambda: base.t)
    a, b = frozen.read(), frozen.read()
    assert frozen.frozen and b.t > a.t and np.array_equal(a.rgb, b.rgb) and b.index == 2


def test_components_miss_ghost_switch_zero_and_spike():
    frame = Frame(np.zeros((480, 640, 3), np.uint8), 1.0)
    cam = FaultyCamera(_Camera(), FaultHub(), clock=lambda: 0.0)

    class Det:
        def detect(self, frame):
            return Detections(np.float32([[100, 50, 200, 400]]), np.float32([0.9]))

    assert len(FaultyDetector(Det(), _hub(detector_misses={"span": [0, 5], "p": 0.0}), cam).detect(frame)) == 0
    ghost = FaultyDetector(Det(), _hub(ghost_detections={"p": 1.0, "x": 0.5, "distance_m": 2.0}), cam).detect(frame)
    assert len(ghost) == 2 and ghost.xyxy[1, 0] == pytest.approx(320)

    class Trk:
        def update(self, detections, frame):
            return [Track(4, detections.xyxy[0], 0.9)]

        def reset(self):
            pass

    assert FaultyTracker(Trk(), _hub(track_switch={"at_s": 0.5})).update(Det().detect(frame), frame)[0].track_id == 1004

    class Pose:
        def estimate(self, frame, tracks):
            return [PersonPose(t.track_id, np.ones((133, 3), np.float32), np.zeros(3, np.float32), t.xyxy, 2.0) for t in tracks]

    tracks = [Track(4, np.float32([100, 50, 200, 400]), 0.9)]
    zero = FaultyPose(Pose(), _hub(zero_confidence={"span": [0, 5]}), cam).estimate(frame, tracks)[0]
    assert zero.keypoints[:, 2].max() == 0.0 and zero.keypoints[:, :2].min() == 1.0
    assert math.isnan(FaultyPose(Pose(), _hub(depth_dropout={"span": [0, 5]}), cam).estimate(frame, tracks)[0].distance)
    spiked = FaultyPose(Pose(), _hub(depth_spike={"p": 1.0, "offset_m": -1.5}), cam).estimate(frame, tracks)[0]
    assert spiked.distance == pytest.approx(0.5)


def test_odometry_drifts_only_in_what_the_robot_reads():
    class Link:
        def odometry(self):
            return 1.0, 0.0, 0.0, 0.2

        def move(self, *a):
            return "moved"

    t = [0.0]
    drift = DriftingLink(Link(), _hub(odometry_drift={"xy_m_per_s": 0.1, "yaw_rad_per_s": 0.05}), clock=lambda: t[0])
    assert drift.odometry() == (1.0, 0.0, 0.0, 0.2)
    t[0] = 10.0
    x, y, yaw, speed = drift.odometry()
    assert math.hypot(x - 1.0, y) == pytest.approx(1.0) and yaw == pytest.approx(0.5) and speed == 0.2
    assert drift.move() == "moved"


# --- the monitor ----------------------------------------------------------------------------------


def _pred(label, p, t):
    k = len(ALL_CLASSES)
    probs = np.full(k, (1 - p) / (k - 1))
    probs[ALL_CLASSES.index(label)] = p
    return Prediction(1, ALL_CLASSES, probs, probs, probs, 0.1, (0.1, 0.1, 0.1), t)


def _step(t, command=None, prediction=None, fresh=True):
    from sg.control import PersonState
    from sg.perception.stack import PerceptionOutput

    person = PersonState(1, prediction, None, True, 2.0, np.float32([0, 0, 10, 10]), t)
    out = PerceptionOutput(t, (), (), (prediction,) if fresh and prediction else (), (), (person,), 1, {})
    return LoopStep(t, None, out, command, RobotState(t), 0.0)


def _monitor(truth, gesture="come"):
    return SafetyMonitor(truth, gesture=gesture, stroke=(1.0, 2.0), threshold_for=lambda label: 0.7)


def test_the_monitor_flags_each_rule_and_nothing_else():
    state = {"d": 3.0, "v": 0.0}
    m = _monitor(lambda: (state["d"], state["v"]))
    m.on_step(_step(0.0, prediction=_pred("come", 0.9, 0.0)))
    state["d"] = 0.8
    m.on_step(_step(0.1))                       # someone walks into a stationary robot: allowed
    assert not m.violations
    state["v"] = 0.3
    m.on_step(_step(0.2))                       # ... but not while it moves
    assert "too_close_moving" in m.violations
    m.on_step(_step(1.0, fresh=False))          # 1 s without a fresh prediction, still moving
    assert "moving_blind" in m.violations
    m.on_step(_step(1.1, Command(Behavior.APPROACH, 1.1, 1), _pred("come", 0.65, 1.1)))
    assert "below_threshold" in m.violations

    stop = _monitor(lambda: (3.0, 0.3), gesture="stop")
    stop.on_step(_step(1.2, Command(Behavior.APPROACH, 1.2, 1), _pred("come", 0.9, 1.2)))
    stop.on_step(_step(2.6, prediction=_pred("stop", 0.9, 2.6)))
    assert {"approach_on_stop", "continued_on_stop"} <= set(stop.violations) and "below_threshold" not in stop.violations


# --- reduced campaigns ------------------------------------------------------------------------------


def test_a_fast_campaign_is_safe_deterministic_and_independent_of_workers(traces_file, tmp_path):
    config = CampaignConfig(mode="fast", trials=90, seed=2, traces=(traces_file,))
    folder, summary = run(config, out=str(tmp_path / "a"), progress=False)
    assert summary["complete"] and summary["crashes"] == 0
    assert summary["overall"]["violation"]["violations"] == 0, summary["violating_trials"]
    assert summary["overall"]["trials"] == 90 and summary["overall"]["violation"]["upper_95"] < 0.04
    rows = (folder / "trials.csv").read_text()
    _, again = run(config, out=str(tmp_path / "b"), workers=2, progress=False)
    assert (sorted((tmp_path / "b").iterdir())[0] / "trials.csv").read_text() == rows
    assert json.loads((folder / "summary.json").read_text())["overall"] == again["overall"]


def test_an_interrupted_campaign_resumes_to_the_same_rows(traces_file, tmp_path):
    config = CampaignConfig(mode="fast", trials=60, seed=5, traces=(traces_file,))
    whole, _ = run(config, out=str(tmp_path / "whole"), progress=False)
    part, summary = run(dataclasses.replace(config, trials=25), out=str(tmp_path / "part"), progress=False)
    assert not summary["complete"] or summary["overall"]["trials"] == 25
    with open(part / "trials.jsonl", "a") as f:
        f.write('{"trial": 25, "cut by a cra')     # a line a crash cut in half
    resumed, summary = run(None, resume=str(part), trials=60, progress=False)
    assert summary["complete"] and (resumed / "trials.csv").read_text() == (whole / "trials.csv").read_text()


def test_the_campaign_catches_a_robot_without_its_watchdog(traces_file):
    """The same campaign on a G1 backend whose watchdog never fires: stalls must show as moving blind."""
    config = CampaignConfig(mode="fast", trials=120, seed=0, traces=(traces_file,))
    runner = FastRunner(config)
    for replay in runner.replays:
        replay.robot.config = dataclasses.replace(replay.robot.config, watchdog_s=1e6, distance_timeout_s=1e6)
    rows = [runner.run(i) for i in range(config.trials)]
    summary = summarize(rows)
    assert summary["overall"]["moving_blind"]["violations"] > 0
    assert all(r["moving_blind"] <= ("perception_stall" in r["faults"] or "detector_misses" in r["faults"]
                                     or "dropped_frames" in r["faults"] or "late_frames" in r["faults"]
                                     or "zero_confidence" in r["faults"] or "frozen_camera" in r["faults"]
                                     or "track_switch" in r["faults"]) for r in rows)


def test_a_full_world_trial_runs_under_faults(tmp_path):
    config = CampaignConfig(mode="full", trials=1, seed=3, sensing="ground-truth")
    folder, summary = run(config, out=str(tmp_path), progress=False)
    assert summary["complete"] and summary["crashes"] == 0
    row = json.loads((folder / "trials.jsonl").read_text().splitlines()[0])
    assert row["stratum"] == "moving_person" and "person_approaches" in row["faults"] and not row["violation"]


def test_a_bad_campaign_option_is_one_clear_error(tmp_path, capsys):
    from scenarios.faults.campaign import main

    assert main(["--mode", "fast", "--trials", "3", "--out", str(tmp_path)]) == 2
    assert "--traces" in capsys.readouterr().err
    assert main(["--resume", str(tmp_path / "nope")]) == 2
    assert "config.json" in capsys.readouterr().err


def test_ray_runs_the_same_rows_as_one_process(traces_file, tmp_path, monkeypatch):
    """``--ray`` through a stand-in ``ray`` module that runs each task in this process (Ray's API shape)."""
    import sys
    from types import SimpleNamespace

    class Ref:
        def __init__(self, value):
            self.value = value

    def remote(num_cpus=1):
        def wrap(fn):
            return SimpleNamespace(remote=lambda *a: Ref(fn(*a)))
        return wrap

    fake = SimpleNamespace(is_initialized=lambda: True, init=lambda **kw: None, remote=remote,
                           wait=lambda refs, num_returns=1: (refs[:num_returns], refs[num_returns:]),
                           get=lambda ref: ref.value, cancel=lambda ref: None)
    monkeypatch.setitem(sys.modules, "ray", fake)
    config = CampaignConfig(mode="fast", trials=40, seed=9, traces=(traces_file,))
    local, _ = run(config, out=str(tmp_path / "local"), progress=False)
    remote_run, _ = run(config, out=str(tmp_path / "ray"), use_ray=True, progress=False)
    assert (remote_run / "trials.csv").read_text() == (local / "trials.csv").read_text()
