"""Forward kinematics: rigid bones under any pose, exact two-link IK, finger flexion direction."""

from __future__ import annotations

import numpy as np
import pytest

from sg.core import skeleton as sk
from sim.motion.hand import SHAPES, TIP, hand_points
from sim.motion.human import Body, Pose, forward_kinematics, two_link

# Every segment of the kinematic tree whose ends are both keypoints. (Shoulder breadth is not one:
# each shoulder hangs off the neck base on its clavicle, so a shrug narrows it, as in people.)
TREE_BONES = [(5, 7), (7, 9), (6, 8), (8, 10), (11, 13), (13, 15), (12, 14), (14, 16), (11, 12)] + [
    (o + p, o + j) for o in (sk.LEFT_HAND_OFFSET, sk.RIGHT_HAND_OFFSET) for j, p in enumerate(sk.HAND21_PARENTS) if p >= 0
] + [(15, 17), (15, 18), (15, 19), (16, 20), (16, 21), (16, 22), (9, 91), (10, 112)]


def _random_pose(body: Body, n: int, rng: np.random.Generator) -> Pose:
    pose = Pose.standing(body, n)
    pose.pelvis_pos += rng.normal(0, 0.03, (n, 3))
    pose.pelvis_rpy = rng.normal(0, 0.2, (n, 3))
    pose.spine_rpy = rng.normal(0, 0.3, (n, 3))
    pose.head_rpy = rng.normal(0, 0.5, (n, 3))
    pose.clavicle = rng.normal(0, 0.1, (n, 2))
    pose.wrist_target = rng.normal(0, 0.6, (n, 2, 3))   # often out of reach: IK must clamp, not stretch
    pose.swivel = rng.uniform(-1, 2, (n, 2))
    pose.hand_dir = rng.normal(0, 1, (n, 2, 3))
    pose.palm_normal = rng.normal(0, 1, (n, 2, 3))
    pose.hand_follow = rng.uniform(0, 1, (n, 2))
    pose.anchor = [8, 4]
    pose.anchor_weight = rng.uniform(0, 1, (n, 2))
    pose.fingers = rng.uniform(-0.3, 1.6, (n, 2, 20))
    pose.ankle_target = pose.ankle_target + rng.normal(0, 0.2, (n, 2, 3))
    pose.foot_yaw = rng.normal(0, 0.5, (n, 2))
    return pose


@pytest.mark.parametrize("stature", [1.50, 1.72, 1.95])
def test_bone_lengths_are_constant_under_random_poses(stature):
    body = Body.from_stature(stature)
    joints = forward_kinematics(body, _random_pose(body, 200, np.random.default_rng(1)))
    idx = np.asarray(TREE_BONES)
    lengths = np.linalg.norm(joints[:, idx[:, 1]] - joints[:, idx[:, 0]], axis=-1)
    assert np.abs(lengths - lengths[0]).max() < 1e-6
    upper_arm = np.linalg.norm(joints[:, 7] - joints[:, 5], axis=-1)
    np.testing.assert_allclose(upper_arm, body.upper_arm, atol=1e-9)


def test_face_is_rigid_on_the_head():
    body = Body.from_stature(1.8)
    joints = forward_kinematics(body, _random_pose(body, 50, np.random.default_rng(2)))
    head = joints[:, list(range(5)) + list(range(sk.FACE.start, sk.FACE.stop))]
    pairwise = np.linalg.norm(head[:, :, None] - head[:, None, :], axis=-1)
    assert np.abs(pairwise - pairwise[0]).max() < 1e-6


def test_standing_pose_has_human_proportions():
    body = Body.from_stature(1.75)
    j = forward_kinematics(body, Pose.standing(body, 1))[0]
    assert j[5, 2] == pytest.approx(0.818 * 1.75, abs=0.03)          # shoulder height
    assert j[11, 2] == pytest.approx(0.53 * 1.75, abs=0.03)          # hip joint height
    assert j[sk.FACE, 2].max() < 1.75 and j[1, 2] == pytest.approx(0.936 * 1.75, abs=0.03)  # eyes
    assert j[17:23, 2].max() < 0.02 and j[17:23, 2].min() >= 0.0      # feet on the floor
    assert j[5, 1] > 0 > j[6, 1]                                       # left is +y
    assert j[0, 0] > j[3, 0]                                           # nose in front of the ears: facing +x


def test_two_link_is_exact_and_reaches_reachable_targets():
    rng = np.random.default_rng(3)
    root = np.zeros((100, 3))
    target = rng.normal(0, 0.3, (100, 3))
    mid, end = two_link(root, target, 0.3, 0.25, rng.normal(0, 1, (100, 3)))
    np.testing.assert_allclose(np.linalg.norm(mid - root, axis=1), 0.3, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(end - mid, axis=1), 0.25, atol=1e-12)
    reachable = (np.linalg.norm(target, axis=1) < 0.54) & (np.linalg.norm(target, axis=1) > 0.06)
    np.testing.assert_allclose(end[reachable], target[reachable], atol=1e-6)


def test_flexion_curls_fingers_toward_the_palm():
    open_hand = hand_points(0.19, 0.085, SHAPES["open"][None])[0]
    fist = hand_points(0.19, 0.085, SHAPES["fist"][None])[0]
    bent = SHAPES["open"].copy()
    bent[5::4] = np.radians(45.0)   # every finger's knuckle (MCP) at 45 degrees
    half = hand_points(0.19, 0.085, bent[None])[0]
    for finger in ("index", "middle", "ring", "pinky"):
        tip = TIP[finger]
        assert half[tip, 2] > open_hand[tip, 2] + 0.03        # +w is out of the palm
        assert np.linalg.norm(fist[tip]) < 0.6 * np.linalg.norm(open_hand[tip])
        assert 0.0 < fist[tip, 2] < 0.05                        # a fist's fingertips rest on the palm
    assert open_hand[TIP["middle"], 0] == pytest.approx(0.19, abs=0.02)   # hand length wrist -> middle tip
    assert open_hand[TIP["index"], 1] > 0 > open_hand[TIP["pinky"], 1]   # thumb side is +v


def test_hand_points_rejects_wrong_angle_count():
    with pytest.raises(ValueError, match="20 values"):
        hand_points(0.19, 0.085, np.zeros((3, 19)))
