"""Synthetic recordings for the world tests (built with the motion library's body model)."""

from __future__ import annotations

import numpy as np
import pytest

APPEARANCE = {"skin": [0.8, 0.6, 0.5], "shirt": [0.7, 0.2, 0.2], "trousers": [0.1, 0.1, 0.3], "hair": [0.1, 0.05, 0.0]}


def make_recording(n: int = 60, label: str = "wave", right_wrist=None, left_wrist=None, fps: float = 30.0,
                   participant: str = "syn01", phases=((0.5, 1.5),)):
    """A standing person; optional (n,3) chest-frame wrist targets for either hand."""
    # Imported here so that a change in the motion library cannot break collection of its own tests.
    from sim.motion.human import Body, Pose, forward_kinematics
    from sim.motion.recording import Recording

    body = Body.from_stature(1.75)
    pose = Pose.standing(body, n)
    if right_wrist is not None:
        pose.wrist_target[:, 1] = right_wrist
    if left_wrist is not None:
        pose.wrist_target[:, 0] = left_wrist
    joints = forward_kinematics(body, pose).astype(np.float32)
    meta = {"generator": "tests", "seed": 0, "stature_m": 1.75, "handedness": "right", "appearance": APPEARANCE}
    return Recording(joints, fps, label, participant, np.asarray(phases, np.float32).reshape(-1, 2), meta)


def waving(n: int = 60) -> np.ndarray:
    """Right wrist targets of a wave: hand up beside the head, swinging sideways."""
    t = np.arange(n) / 30.0
    return np.stack([0.15 * np.ones(n), -0.35 + 0.12 * np.sin(2 * np.pi * 1.5 * t), 0.15 * np.ones(n)], -1)


@pytest.fixture
def standing_recording() -> Recording:
    """Two seconds of a person standing still."""
    return make_recording()


@pytest.fixture
def waving_recording() -> Recording:
    """Two seconds of a right-hand wave."""
    return make_recording(right_wrist=waving())


@pytest.fixture
def recording_factory():
    """``make_recording`` (standing person with optional wrist targets) for tests that build their own."""
    return make_recording


@pytest.fixture
def wave_targets():
    """``waving(n)``: right-wrist targets of a wave."""
    return waving
