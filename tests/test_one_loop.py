"""One per-frame loop: ``sg.hardware.deploy`` on a recorded video and a simulated trial both run ``sg.runtime.loop.GreeterLoop``.

The deployment runs with stand-ins at the model edge only (a detector that sees one person, a
pose estimator with fixed keypoints); camera, stack, recognizer, policy, dry-run G1 and the loop
are the real ones. No other module may hand-roll the loop: perception, policy and robot are
called per frame from ``sg/runtime/loop.py`` alone.
"""

from __future__ import annotations

import ast
import csv
from pathlib import Path

import cv2
import numpy as np
import pytest

from sg.core.types import Detections, PersonPose
from sg.runtime.loop import GreeterLoop

ROOT = Path(__file__).resolve().parents[1]
N_FRAMES = 24


class _OnePerson:
    """Detector stand-in: one person in the middle of every frame."""

    def __init__(self, config):
        self.config = config

    def detect(self, frame):
        return Detections(np.array([[270, 60, 370, 420]], np.float32), np.array([0.9], np.float32))


class _FixedPose:
    """Pose stand-in: the same confident keypoints in each person's box."""

    def __init__(self, config):
        self.config = config

    def estimate(self, frame, tracks):
        rng = np.random.default_rng(frame.index)
        out = []
        for track in tracks:
            kp = np.zeros((133, 3), np.float32)
            kp[:, 0] = 320 + rng.normal(0, 2, 133)
            kp[:, 1] = 240 + rng.normal(0, 2, 133)
            kp[:, 2] = 0.9
            out.append(PersonPose(track.track_id, kp, np.array([0.0, 0.0, 0.95], np.float32), track.xyxy))
        return out


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    path = tmp_path_factory.mktemp("video") / "session.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
    for i in range(N_FRAMES):
        bgr = np.full((480, 640, 3), 40, np.uint8)
        bgr[100:140, 100 + 4 * i:140 + 4 * i] = 255
        writer.write(bgr)
    writer.release()
    return path


@pytest.fixture()
def counted_steps(monkeypatch):
    """Counts the passes of ``GreeterLoop.step`` per loop instance."""
    counts: dict[int, int] = {}
    step = GreeterLoop.step

    def counting(self):
        counts[id(self)] = counts.get(id(self), 0) + 1
        return step(self)

    monkeypatch.setattr(GreeterLoop, "step", counting)
    return counts


def test_deploy_dry_run_and_a_simulated_trial_run_the_same_loop(tmp_path, monkeypatch, video, checkpoint,
                                                                counted_steps):
    import sg.hardware.onnx_detector
    import sg.hardware.onnx_pose
    from sg.hardware.deploy import main

    monkeypatch.setattr(sg.hardware.onnx_detector, "OnnxDetector", _OnePerson)
    monkeypatch.setattr(sg.hardware.onnx_pose, "OnnxPoseEstimator", _FixedPose)
    out = tmp_path / "runs"
    assert main(["--camera", str(video), "--det-model", "d.onnx", "--pose-model", "p.onnx", "--checkpoint",
                 str(checkpoint), "--out", str(out), "--dry-run", "--no-progress", "--cpu", "--threads", "1"]) == 0
    (folder,) = out.iterdir()
    with open(folder / "frames.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == N_FRAMES and sum(int(r["tracks"]) for r in rows) == N_FRAMES
    # Every frame was one pass of GreeterLoop.step; the last pass found the end of the video.
    assert list(counted_steps.values()) == [N_FRAMES + 1]

    from scenarios.trial import TrialConfig, TrialSpec, make_closed_loop
    from sg.runtime.backends import load_recognizer
    from sim.motion.gestures import perform
    from sim.motion.participants import make_pool

    counted_steps.clear()
    recording = perform(make_pool("lab")[0], "wave", 0, lead_in_s=0.3, jitter_lead_in=False)
    spec = TrialSpec(index=0, participant="P", gesture="wave", take=0, recording=recording, seed=0, distance_m=2.2)
    closed = make_closed_loop(load_recognizer(str(checkpoint)), sensing="ground-truth")
    try:
        world_steps = []
        world_step = closed.world.step
        monkeypatch.setattr(closed.world, "step", lambda: (world_steps.append(1), world_step()))
        record = closed.run(spec, TrialConfig(decision_timeout_s=0.2))
    finally:
        closed.close()
    assert not record.error
    # One pass of the same GreeterLoop.step per simulated frame, nothing else stepping the robot's side.
    assert list(counted_steps.values()) == [len(world_steps)] and len(world_steps) > 30


_PER_FRAME_CALLS = {"decide": ("policy",), "step": ("stack", "perception"), "execute": ("robot",),
                    "observe": ("robot",)}


def _receiver(node: ast.expr) -> str:
    """The last name of a call's receiver: ``self.loop.policy`` -> ``policy``."""
    if isinstance(node, ast.Attribute):
        return node.attr
    if isinstance(node, ast.Name):
        return node.id
    return ""


def _loop_calls(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, call) of perception, policy and robot calls made inside a for/while body."""
    found = []
    for loop in ast.walk(tree):
        if not isinstance(loop, (ast.For, ast.While, ast.AsyncFor)):
            continue
        for node in ast.walk(loop):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
                receivers = _PER_FRAME_CALLS.get(node.func.attr, ())
                name = _receiver(node.func.value).lower()
                if any(name.endswith(r) for r in receivers):
                    found.append((node.lineno, f"{name}.{node.func.attr}("))
            if isinstance(node, ast.Call) and _receiver(node.func) == "make_observation":
                found.append((node.lineno, "make_observation("))
    return found


# The contract checks drive one interface at a time on constructed inputs, never perception into a
# policy into a robot: they are the interfaces' tests, shipped so a new backend can run them.
NOT_A_LOOP = {ROOT / "sg" / "runtime" / "contracts.py"}


def test_no_module_but_sg_loop_runs_a_per_frame_loop():
    offenders = []
    for package in ("sg", "scenarios", "policies", "sim", "tools", "scripts"):
        for path in sorted((ROOT / package).rglob("*.py")):
            if path in NOT_A_LOOP:
                continue
            for line, call in _loop_calls(ast.parse(path.read_text(), str(path))):
                offenders.append(f"{path.relative_to(ROOT)}:{line} {call}")
    assert not offenders, "per-frame loops outside sg/runtime/loop.py:\n" + "\n".join(offenders)


def test_the_loop_check_sees_a_hand_rolled_loop():
    source = "for frame in frames:\n    out = self.stack.step(frame)\n    cmd = policy.decide(obs, t)\n"
    assert [call for _, call in _loop_calls(ast.parse(source))] == ["stack.step(", "policy.decide("]
