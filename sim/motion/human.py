"""A kinematic human: body dimensions, a pose over time, and forward kinematics to COCO-WholeBody 133.

The chain: pelvis (free) -> lumbar -> thorax (the "chest frame", origin at the neck base)
-> neck -> head (face rigid on it); thorax -> clavicles -> arms; pelvis -> legs. Arms and
legs are two-link chains solved analytically from an end target plus a pole (elbow or knee
direction), then the hand hangs rigidly off the wrist. Every keypoint is the end of a rigid
segment, so bone lengths are exactly constant whatever the pose.

Participant frame: +x forward, +y the subject's left, +z up, metres. Segment proportions of
stature follow Drillis & Contini (shoulder 0.818 H, hip joint 0.53 H, upper arm 0.186 H,
forearm 0.146 H, hand 0.108 H, thigh 0.245 H, shank 0.246 H, foot 0.152 H).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from sg.core import skeleton as sk
from sim.motion import face
from sim.motion.hand import SHAPES, hand_points

LEFT, RIGHT = 0, 1
SIDE_SIGN = (1.0, -1.0)  # +y is the subject's left


@dataclass(frozen=True)
class Body:
    """Segment dimensions of one person, metres."""

    stature: float
    upper_arm: float
    forearm: float
    hand_length: float
    hand_breadth: float
    thigh: float
    shank: float
    foot_length: float
    ankle_height: float
    shoulder_half: float      # neck base to shoulder joint, lateral
    hip_half: float           # pelvis centre to hip joint, lateral
    lumbar: float             # pelvis centre to the lumbar joint
    thorax: float             # lumbar joint to the thoracic joint
    upper_trunk: float        # thoracic joint to the neck base
    neck: float               # neck base to the head pivot
    head_scale: float         # face template scale (1 = a 1.75 m adult's head)

    @classmethod
    def from_stature(cls, stature: float, *, arm: float = 1.0, leg: float = 1.0, shoulders: float = 1.0,
                     hips: float = 1.0, head: float = 1.0, hand: float = 1.0, trunk: float = 1.0) -> "Body":
        """Dimensions from stature (m) and multiplicative proportion factors (1 = average)."""
        h = stature
        leg_len = (0.245 + 0.246) * h * leg
        ankle = 0.039 * h
        hip_height = ankle + leg_len
        # Trunk and neck fill the rest of the stature up to the head pivot (0.873 H on average).
        head_pivot_to_top = 0.127 * h * head
        rest = h - head_pivot_to_top - hip_height
        neck = 0.040 * h * trunk
        trunk_len = rest - neck
        return cls(
            stature=h,
            upper_arm=0.186 * h * arm,
            forearm=0.146 * h * arm,
            hand_length=0.108 * h * hand,
            hand_breadth=0.108 * h * hand * 0.45,
            thigh=0.245 * h * leg,
            shank=0.246 * h * leg,
            foot_length=0.152 * h,
            ankle_height=ankle,
            shoulder_half=0.112 * h * shoulders,
            hip_half=0.055 * h * hips,
            lumbar=0.17 * trunk_len,
            thorax=0.42 * trunk_len,
            upper_trunk=0.41 * trunk_len,
            neck=neck,
            head_scale=h / face.REFERENCE_STATURE_M * head,
        )

    @property
    def arm_length(self) -> float:
        """Shoulder to wrist, fully extended."""
        return self.upper_arm + self.forearm

    @property
    def leg_length(self) -> float:
        """Hip to ankle, fully extended."""
        return self.thigh + self.shank

    def shoulder_in_chest(self, side: int) -> np.ndarray:
        """Shoulder joint in the chest frame (origin at the neck base)."""
        return np.array([-0.01 * self.stature, SIDE_SIGN[side] * self.shoulder_half, -0.015 * self.stature])

    def head_pivot_in_chest(self) -> np.ndarray:
        """Head pivot in the neck frame, which coincides with the chest frame at zero neck angles."""
        return np.array([0.006 * self.stature, 0.0, self.neck])


@dataclass
class Pose:
    """Joint angles and limb targets over T frames (built up by motion layers, then solved by FK).

    Angles are radians; ``*_rpy`` are (roll, pitch, yaw) with positive pitch bending forward,
    positive roll leaning to the subject's right, positive yaw turning left. Arm targets and hand
    directions are in the chest frame; leg targets in the participant frame.
    """

    pelvis_pos: np.ndarray          # (T, 3) pelvis centre (between the hip joints)
    pelvis_rpy: np.ndarray          # (T, 3)
    spine_rpy: np.ndarray           # (T, 3) total over lumbar + thorax
    head_rpy: np.ndarray            # (T, 3) total over neck + head, relative to the chest
    clavicle: np.ndarray            # (T, 2) shoulder elevation angle, left/right
    wrist_target: np.ndarray        # (T, 2, 3) where the arm's anchor point should go (chest frame)
    anchor: list[int]               # per arm: hand joint 0..20 placed at the target (0 = wrist)
    anchor_weight: np.ndarray       # (T, 2) 0: target is the wrist; 1: target is the anchor joint
    swivel: np.ndarray              # (T, 2) elbow direction: 0 down/back, >0 out to the side
    hand_dir: np.ndarray            # (T, 2, 3) wrist -> knuckles direction (chest frame)
    palm_normal: np.ndarray         # (T, 2, 3) out of the palm (chest frame)
    hand_follow: np.ndarray         # (T, 2) 1: hand continues the forearm, 0: hand_dir as given
    fingers: np.ndarray             # (T, 2, 20) finger angles, see sim.motion.hand
    ankle_target: np.ndarray        # (T, 2, 3) ankle positions (participant frame)
    foot_yaw: np.ndarray            # (T, 2)

    @property
    def num_frames(self) -> int:
        """Number of frames T."""
        return int(self.pelvis_pos.shape[0])

    @classmethod
    def standing(cls, body: Body, num_frames: int, stance_half: float | None = None, toe_out: float = 0.12) -> "Pose":
        """Upright neutral stance, arms hanging, hands relaxed, feet on the floor either side of the origin."""
        n = num_frames
        half = body.hip_half + 0.01 if stance_half is None else stance_half
        lateral = half - body.hip_half
        pelvis_z = body.ankle_height + np.sqrt((0.993 * body.leg_length) ** 2 - lateral ** 2)
        hang = np.zeros((2, 3))
        hand_dir = np.zeros((2, 3))
        palm = np.zeros((2, 3))
        for side in (LEFT, RIGHT):
            shoulder = body.shoulder_in_chest(side)
            hang[side] = shoulder + np.array([0.04 * body.stature, SIDE_SIGN[side] * 0.03 * body.stature, -0.96 * body.arm_length])
            hand_dir[side] = [0.1, 0.0, -1.0]
            palm[side] = [-0.3, -SIDE_SIGN[side], 0.0]
        ankles = np.array([[0.0, half, body.ankle_height], [0.0, -half, body.ankle_height]])
        return cls(
            pelvis_pos=np.tile([0.0, 0.0, pelvis_z], (n, 1)),
            pelvis_rpy=np.zeros((n, 3)),
            spine_rpy=np.zeros((n, 3)),
            head_rpy=np.zeros((n, 3)),
            clavicle=np.zeros((n, 2)),
            wrist_target=np.tile(hang, (n, 1, 1)),
            anchor=[0, 0],
            anchor_weight=np.zeros((n, 2)),
            swivel=np.full((n, 2), 0.25),
            hand_dir=np.tile(hand_dir, (n, 1, 1)),
            palm_normal=np.tile(palm, (n, 1, 1)),
            hand_follow=np.ones((n, 2)),
            fingers=np.tile(SHAPES["relaxed"], (n, 2, 1)),
            ankle_target=np.tile(ankles, (n, 1, 1)),
            foot_yaw=np.tile([toe_out, -toe_out], (n, 1)),
        )


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """(T, 3, 3) Rz(yaw) Ry(pitch) Rx(roll) from (T, 3) roll, pitch, yaw; positive pitch tips +x down."""
    return Rotation.from_euler("ZYX", np.asarray(rpy, float)[:, ::-1]).as_matrix()


def _apply(rot: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """Rotate (3,) or (T, 3) vectors by (T, 3, 3) rotations."""
    if vec.ndim == 1:
        return np.einsum("tij,j->ti", rot, vec)
    return np.einsum("tij,tj->ti", rot, vec)


def _unit(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    safe = norm > 1e-9
    return np.where(safe, v / np.where(safe, norm, 1.0), fallback)


def two_link(root: np.ndarray, target: np.ndarray, l1: float, l2: float, pole: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Analytic two-bone IK: (middle joint, end) with |mid-root| = l1 and |end-mid| = l2 exactly."""
    delta = target - root
    dist = np.linalg.norm(delta, axis=-1, keepdims=True)
    axis = _unit(delta, np.array([0.0, 0.0, -1.0]))
    reach = np.clip(dist, abs(l1 - l2) + 1e-4, (l1 + l2) * (1.0 - 1e-5))
    cos_a = np.clip((l1 ** 2 + reach ** 2 - l2 ** 2) / (2.0 * l1 * reach), -1.0, 1.0)
    sin_a = np.sqrt(1.0 - cos_a ** 2)
    across = pole - np.sum(pole * axis, axis=-1, keepdims=True) * axis
    fallback = np.cross(axis, np.array([0.0, 1.0, 0.0]))
    across = _unit(across, _unit(fallback, np.array([1.0, 0.0, 0.0])))
    mid = root + l1 * (cos_a * axis + sin_a * across)
    end = mid + l2 * _unit(root + reach * axis - mid, axis)
    return mid, end


def head_frame(body: Body, pose: Pose) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Chest and head frames: (chest_rot, chest_origin, head_rot, head_origin), participant frame."""
    pelvis_rot = rpy_matrix(pose.pelvis_rpy)
    lumbar_rot = pelvis_rot @ rpy_matrix(0.4 * pose.spine_rpy)
    lumbar = pose.pelvis_pos + _apply(pelvis_rot, np.array([-0.01 * body.stature, 0.0, body.lumbar]))
    chest_rot = lumbar_rot @ rpy_matrix(0.6 * pose.spine_rpy)
    thoracic = lumbar + _apply(lumbar_rot, np.array([0.0, 0.0, body.thorax]))
    neck_base = thoracic + _apply(chest_rot, np.array([0.0, 0.0, body.upper_trunk]))
    neck_rot = chest_rot @ rpy_matrix(0.4 * pose.head_rpy)
    head_origin = neck_base + _apply(neck_rot, body.head_pivot_in_chest())
    head_rot = neck_rot @ rpy_matrix(0.6 * pose.head_rpy)
    return chest_rot, neck_base, head_rot, head_origin


def head_in_chest(body: Body, pose: Pose, point: np.ndarray) -> np.ndarray:
    """(T, 3) a head-frame point (metres, 1.75 m head) expressed in the chest frame."""
    chest_rot, chest_origin, head_rot, head_origin = head_frame(body, pose)
    world = head_origin + _apply(head_rot, body.head_scale * np.asarray(point))
    return np.einsum("tji,tj->ti", chest_rot, world - chest_origin)


def forward_kinematics(body: Body, pose: Pose) -> np.ndarray:
    """(T, 133, 3) COCO-WholeBody keypoints in the participant frame."""
    n = pose.num_frames
    out = np.zeros((n, sk.NUM_WHOLEBODY, 3))
    chest_rot, neck_base, head_rot, head_origin = head_frame(body, pose)
    head_local = face.head_points(body.head_scale)
    head_world = head_origin[:, None, :] + np.einsum("tij,kj->tki", head_rot, head_local)
    out[:, 0:5] = head_world[:, 0:5]
    out[:, sk.FACE] = head_world[:, 5:]
    pelvis_rot = rpy_matrix(pose.pelvis_rpy)
    for side in (LEFT, RIGHT):
        sign = SIDE_SIGN[side]
        # Shoulder: the clavicle elevates the shoulder joint about the neck base.
        rest = body.shoulder_in_chest(side)
        elev = sign * pose.clavicle[:, side]
        shoulder_local = np.stack([np.full(n, rest[0]), rest[1] * np.cos(elev) - rest[2] * np.sin(elev),
                                   rest[1] * np.sin(elev) + rest[2] * np.cos(elev)], -1)
        shoulder = neck_base + _apply(chest_rot, shoulder_local)
        hand_rot = _hand_rotation(chest_rot, pose, side)
        local = hand_points(body.hand_length, body.hand_breadth, pose.fingers[:, side])
        anchor_offset = pose.anchor_weight[:, side, None] * np.einsum("tij,tj->ti", hand_rot, local[:, pose.anchor[side]])
        target = neck_base + _apply(chest_rot, pose.wrist_target[:, side]) - anchor_offset
        swivel = pose.swivel[:, side]
        pole_local = np.stack([-0.35 * np.cos(swivel) + 0.2 * np.sin(swivel), sign * np.sin(swivel), -np.cos(swivel)], -1)
        elbow, wrist = two_link(shoulder, target, body.upper_arm, body.forearm, _apply(chest_rot, pole_local))
        # The hand may continue the forearm (relaxed wrist) instead of its own direction.
        follow = pose.hand_follow[:, side]
        if np.any(follow > 0):
            forearm = _unit(wrist - elbow, np.array([0.0, 0.0, -1.0]))
            hand_rot = _hand_rotation(chest_rot, pose, side, forearm=forearm, follow=follow)
        hand_world = wrist[:, None, :] + np.einsum("tij,tkj->tki", hand_rot, local)
        base = sk.LEFT_HAND_OFFSET if side == LEFT else sk.RIGHT_HAND_OFFSET
        out[:, base:base + 21] = hand_world
        out[:, (sk.LEFT_SHOULDER, sk.RIGHT_SHOULDER)[side]] = shoulder
        out[:, (sk.LEFT_ELBOW, sk.RIGHT_ELBOW)[side]] = elbow
        out[:, (sk.LEFT_WRIST, sk.RIGHT_WRIST)[side]] = wrist
        _leg(out, body, pose, pelvis_rot, side)
    return out


def _hand_rotation(chest_rot: np.ndarray, pose: Pose, side: int, forearm: np.ndarray | None = None,
                   follow: np.ndarray | None = None) -> np.ndarray:
    """(T, 3, 3) hand frame with columns (knuckle direction, thumb side, palm normal), world frame."""
    along = _apply(chest_rot, pose.hand_dir[:, side])
    if forearm is not None:
        along = along * (1.0 - follow[:, None]) + forearm * follow[:, None]
    along = _unit(along, np.array([0.0, 0.0, -1.0]))
    normal = _apply(chest_rot, pose.palm_normal[:, side])
    normal = normal - np.sum(normal * along, -1, keepdims=True) * along
    normal = _unit(normal, np.cross(along, np.array([0.0, 0.0, 1.0])))
    # Right hand: thumb side = along x normal; the left hand is its mirror image.
    thumb = np.cross(along, normal) if side == RIGHT else np.cross(normal, along)
    return np.stack([along, thumb, normal], axis=-1)


def _leg(out: np.ndarray, body: Body, pose: Pose, pelvis_rot: np.ndarray, side: int) -> None:
    sign = SIDE_SIGN[side]
    hip = pose.pelvis_pos + _apply(pelvis_rot, np.array([0.0, sign * body.hip_half, 0.0]))
    yaw = pose.foot_yaw[:, side]
    forward = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], -1)
    knee, ankle = two_link(hip, pose.ankle_target[:, side], body.thigh, body.shank, forward)
    out[:, (sk.LEFT_HIP, sk.RIGHT_HIP)[side]] = hip
    out[:, (13, 14)[side]] = knee
    out[:, (15, 16)[side]] = ankle
    # Foot points (big toe, small toe, heel) rigid on the ankle, rotated by the foot yaw.
    s = body.foot_length / 0.266
    drop = -body.ankle_height + 0.008
    local = np.array([[0.205 * s, -sign * 0.020 * s, drop], [0.170 * s, sign * 0.035 * s, drop], [-0.055 * s, 0.0, drop]])
    feet = ankle[:, None, :] + np.einsum("tij,kj->tki", Rotation.from_euler("z", yaw[:, None]).as_matrix(), local)
    first = 17 if side == LEFT else 20
    out[:, first:first + 3] = feet
