"""The Unitree G1 model: file locations, names, and the arm motions the greeter performs.

Our own primitive model is ``assets/g1/g1.xml`` (see its README). The official mesh model is
used only for third-person pictures, when ``MENAGERIE_ROOT`` points at a menagerie checkout.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sg.types import Behavior

G1_XML = Path(__file__).resolve().parents[1] / "assets" / "g1" / "g1.xml"

# 29 hinges in Unitree motor order (== qpos hinge order == actuator order).
JOINT_NAMES: tuple[str, ...] = (
    "left_hip_pitch_joint", "left_hip_roll_joint", "left_hip_yaw_joint",
    "left_knee_joint", "left_ankle_pitch_joint", "left_ankle_roll_joint",
    "right_hip_pitch_joint", "right_hip_roll_joint", "right_hip_yaw_joint",
    "right_knee_joint", "right_ankle_pitch_joint", "right_ankle_roll_joint",
    "waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint",
    "left_shoulder_pitch_joint", "left_shoulder_roll_joint", "left_shoulder_yaw_joint",
    "left_elbow_joint", "left_wrist_roll_joint", "left_wrist_pitch_joint", "left_wrist_yaw_joint",
    "right_shoulder_pitch_joint", "right_shoulder_roll_joint", "right_shoulder_yaw_joint",
    "right_elbow_joint", "right_wrist_roll_joint", "right_wrist_pitch_joint", "right_wrist_yaw_joint",
)
PELVIS = "pelvis"
HEAD_BODY = "torso_link"  # the head (and its D435i) is rigidly part of torso_link
CAMERAS = {"greeter": "head_cam", "factory": "head_cam_factory"}  # greeter: 2 deg up; factory: 47.6 deg down
STAND_PELVIS_Z = 0.793  # initial body height of the source model; feet just clear the floor

# Stand pose of the facts table's keyframe: legs and waist 0, arms relaxed.
STAND_CTRL = np.zeros(29)
STAND_CTRL[[15, 16, 18]] = (0.2, 0.2, 1.28)
STAND_CTRL[[22, 23, 25]] = (0.2, -0.2, 1.28)

_J = {name: k for k, name in enumerate(JOINT_NAMES)}


@dataclass(frozen=True)
class ArmMotion:
    """A joint-space motion: keyframes (time s, {joint: angle rad}) relative to the stand pose."""

    name: str
    keys: tuple[tuple[float, dict[str, float]], ...]

    @property
    def duration(self) -> float:
        """Length of the motion in seconds."""
        return self.keys[-1][0]

    def targets(self, t: float) -> np.ndarray:
        """(29,) joint targets at time ``t`` since the start (smooth cosine blend between keys)."""
        q = STAND_CTRL.copy()
        if t <= 0.0 or t >= self.duration:
            return q
        for (t0, k0), (t1, k1) in zip(self.keys[:-1], self.keys[1:]):
            if t0 <= t <= t1:
                s = 0.5 - 0.5 * np.cos(np.pi * (t - t0) / max(t1 - t0, 1e-9))
                for name in set(k0) | set(k1):
                    a = k0.get(name, STAND_CTRL[_J[name]])
                    b = k1.get(name, STAND_CTRL[_J[name]])
                    q[_J[name]] = (1 - s) * a + s * b
                return q
        return q


def _oscillate(t0: float, base: dict[str, float], joint: str, lo: float, hi: float, cycles: int,
               period: float) -> list[tuple[float, dict[str, float]]]:
    keys = []
    for c in range(cycles):
        keys.append((t0 + c * period, {**base, joint: lo}))
        keys.append((t0 + c * period + period / 2, {**base, joint: hi}))
    return keys


# Right-arm conventions of the G1: shoulder_pitch < 0 raises the arm forward, shoulder_roll < 0
# abducts the right arm, elbow 0 holds the forearm at a right angle (elbow > 0 extends it down).
_WAVE_UP = {"right_shoulder_pitch_joint": -1.2, "right_shoulder_roll_joint": -0.5, "right_elbow_joint": -0.2}
_SHAKE = {"right_shoulder_pitch_joint": -0.55, "right_shoulder_roll_joint": -0.1, "right_elbow_joint": 0.45,
          "right_wrist_roll_joint": -1.2}
_SALUTE = {"right_shoulder_pitch_joint": -1.35, "right_shoulder_roll_joint": -1.1, "right_shoulder_yaw_joint": 1.2,
           "right_elbow_joint": -0.9}
_ACK = {"right_shoulder_pitch_joint": -0.35, "right_shoulder_roll_joint": -0.15, "right_elbow_joint": -0.9,
        "right_wrist_roll_joint": -1.4}

ARM_MOTIONS: dict[Behavior, ArmMotion] = {
    Behavior.WAVE_BACK: ArmMotion("wave_back", tuple(
        [(0.0, {}), (0.8, _WAVE_UP)]
        + _oscillate(1.0, _WAVE_UP, "right_shoulder_roll_joint", -0.9, -0.3, 3, 0.8)
        + [(3.6, _WAVE_UP), (4.4, {})])),
    Behavior.HANDSHAKE: ArmMotion("handshake", tuple(
        [(0.0, {}), (1.0, _SHAKE)]
        + _oscillate(1.2, _SHAKE, "right_elbow_joint", 0.3, 0.6, 3, 0.5)
        + [(3.0, _SHAKE), (4.0, {})])),
    Behavior.SALUTE: ArmMotion("salute", ((0.0, {}), (1.0, _SALUTE), (2.5, _SALUTE), (3.4, {}))),
    Behavior.ACKNOWLEDGE: ArmMotion("acknowledge", (
        (0.0, {}), (0.8, _ACK), (1.2, {**_ACK, "waist_pitch_joint": 0.15}), (1.6, _ACK),
        (2.0, {**_ACK, "waist_pitch_joint": 0.15}), (2.4, _ACK), (3.2, {}))),
}


def gait_targets(phase: float, amplitude: float) -> np.ndarray:
    """(29,) stand targets with a walking-like leg swing (animation only: the support carries the base)."""
    q = STAND_CTRL.copy()
    s = np.sin(phase)
    q[_J["left_hip_pitch_joint"]] = -0.35 * amplitude * s
    q[_J["right_hip_pitch_joint"]] = 0.35 * amplitude * s
    q[_J["left_knee_joint"]] = 0.5 * amplitude * max(0.0, s)
    q[_J["right_knee_joint"]] = 0.5 * amplitude * max(0.0, -s)
    q[_J["left_shoulder_pitch_joint"]] += 0.2 * amplitude * s
    q[_J["right_shoulder_pitch_joint"]] -= 0.2 * amplitude * s
    return q


def menagerie_g1_xml() -> Path | None:
    """The official mesh model's ``g1.xml`` under ``MENAGERIE_ROOT``, or None when absent."""
    root = os.environ.get("MENAGERIE_ROOT")
    if not root:
        return None
    path = Path(root) / "unitree_g1" / "g1.xml"
    return path if path.is_file() else None
