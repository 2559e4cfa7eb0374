"""The G1's 29 joints in motor order, its stand pose, and the arm motions of the greeter's behaviours.

One definition for both robots: the MuJoCo G1 (``sim``) plays these motions through its
position actuators, the real G1 (``sg.hardware.g1``) streams their upper-body part over arm_sdk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sg.core.types import Behavior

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

# Stand pose of the facts table's keyframe: legs and waist 0, arms relaxed.
STAND_CTRL = np.zeros(29)
STAND_CTRL[[15, 16, 18]] = (0.2, 0.2, 1.28)
STAND_CTRL[[22, 23, 25]] = (0.2, -0.2, 1.28)

JOINT_INDEX: dict[str, int] = {name: k for k, name in enumerate(JOINT_NAMES)}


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
                    a = k0.get(name, STAND_CTRL[JOINT_INDEX[name]])
                    b = k1.get(name, STAND_CTRL[JOINT_INDEX[name]])
                    q[JOINT_INDEX[name]] = (1 - s) * a + s * b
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
