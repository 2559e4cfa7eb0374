"""Standalone in-between motions: idle of a given length, turning in place, walking into place."""

from __future__ import annotations

import numpy as np
import pytest

from sim.motion.participants import make_pool
from sim.motion.recording import validate_recording
from sim.motion.transitions import idle, turn, walk_in

PERSON = make_pool("adapt")[1]


def _facing(joints: np.ndarray) -> float:
    """Yaw of the facing direction from the shoulder line (left shoulder minus right, turned -90 deg)."""
    across = joints[5] - joints[6]
    return float(np.arctan2(-across[0], across[1]))


def test_idle_has_the_requested_length_and_no_label():
    rec = idle(PERSON, 2.5, take=1, fps=25.0)
    validate_recording(rec, "idle")
    assert rec.num_frames == round(2.5 * 25) and rec.fps == 25.0
    assert rec.label == "unlabeled" and rec.phases.shape == (0, 2)
    assert np.linalg.norm(rec.joints[:, 9] - rec.joints[0, 9], axis=-1).max() < 0.08
    np.testing.assert_array_equal(rec.joints, idle(PERSON, 2.5, take=1, fps=25.0).joints)


@pytest.mark.parametrize("angle", [np.pi / 2, -np.pi / 2, np.pi])
def test_turn_ends_facing_the_new_direction_with_feet_under_the_body(angle):
    rec = turn(PERSON, angle, take=0)
    validate_recording(rec, "turn")
    assert abs(_facing(rec.joints[0])) < 0.15
    end = rec.joints[-1].astype(np.float64)
    error = np.angle(np.exp(1j * (_facing(end) - angle)))
    assert abs(error) < 0.2
    feet_mid = 0.5 * (end[15, :2] + end[16, :2])
    assert np.linalg.norm(feet_mid) < 0.08                  # turned on the spot
    assert rec.joints[:, 17:23, 2].min() >= -1e-6           # never below the floor
    assert rec.meta["end_pose"]["yaw"] == pytest.approx(angle)


def test_walk_in_covers_the_distance_with_steps_and_stops_square():
    rec = walk_in(PERSON, 2.0, take=0, turn_rad=np.pi / 2)
    validate_recording(rec, "walk")
    end = rec.joints[-1].astype(np.float64)
    feet_mid = 0.5 * (end[15, :2] + end[16, :2])
    assert np.linalg.norm(feet_mid - [2.0, 0.0]) < 0.12
    assert abs(np.angle(np.exp(1j * (_facing(end) - np.pi / 2)))) < 0.2
    lift = rec.joints[:, [15, 16], 2] - rec.joints[0, [15, 16], 2]
    assert lift.max() > 0.03                                # feet leave the floor while walking
    assert np.abs(lift[-5:]).max() < 0.01                   # both feet down at the end
    assert rec.meta["end_pose"] == {"x": 2.0, "y": 0.0, "yaw": pytest.approx(np.pi / 2)}
    with pytest.raises(ValueError, match="distance_m"):
        walk_in(PERSON, 0.0)
