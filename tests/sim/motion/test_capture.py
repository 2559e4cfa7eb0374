"""Finger-less capture: a generated take's hands become the importers' relaxed template, nothing else moves."""

from __future__ import annotations

import numpy as np
import pytest

from sg.core import skeleton as sk
from sim.motion.capture import MIXED_WEIGHTS, fingerless, pick_hands
from sim.motion.gestures import perform
from sim.motion.importers.templates import hand_local
from sim.motion.participants import make_pool
from sim.motion.recording import validate_recording

HANDS = np.r_[sk.LEFT_HAND_OFFSET:sk.LEFT_HAND_OFFSET + 21, sk.RIGHT_HAND_OFFSET:sk.RIGHT_HAND_OFFSET + 21]


@pytest.fixture(scope="module")
def come_take():
    return perform(make_pool("lab")[0], "come", 0)


def _shape(points: np.ndarray) -> np.ndarray:
    """Pairwise distances within one hand (rotation- and translation-free)."""
    return np.linalg.norm(points[:, None] - points[None], axis=-1)


@pytest.mark.parametrize("how", ["forearm", "hand-frame"])
def test_both_hands_become_the_rigid_template_and_the_body_stays(come_take, how):
    out = fingerless(come_take, how)
    validate_recording(out)
    body = np.setdiff1d(np.arange(sk.NUM_WHOLEBODY), HANDS)
    np.testing.assert_array_equal(out.joints[:, body], come_take.joints[:, body])
    template = _shape(hand_local(float(come_take.meta["stature_m"])))
    for offset, wrist in ((sk.LEFT_HAND_OFFSET, sk.LEFT_WRIST), (sk.RIGHT_HAND_OFFSET, sk.RIGHT_WRIST)):
        hand = out.joints[:, offset:offset + 21].astype(np.float64)
        np.testing.assert_allclose(hand[:, 0], out.joints[:, wrist], atol=1e-6)
        for t in (0, len(hand) // 2, len(hand) - 1):     # the same shape on every frame: no finger motion
            np.testing.assert_allclose(_shape(hand[t]), template, atol=1e-5)
    assert out.meta["hands"].startswith(f"posed from the wrist ({how})")
    # the beckoning fingers moved in the take; after the transform the hand shape is constant
    moving = _shape(come_take.joints[:, sk.RIGHT_HAND_OFFSET:sk.RIGHT_HAND_OFFSET + 21].astype(np.float64)[0]) - \
        _shape(come_take.joints[:, sk.RIGHT_HAND_OFFSET:sk.RIGHT_HAND_OFFSET + 21].astype(np.float64)[-1])
    assert np.abs(moving).max() > 1e-3


def test_hand_frame_keeps_the_hand_orientation_and_forearm_continues_the_arm(come_take):
    o = sk.RIGHT_HAND_OFFSET
    knuckle = come_take.joints[:, o + 9] - come_take.joints[:, o]
    framed = fingerless(come_take, "hand-frame").joints
    arm = framed[:, sk.RIGHT_WRIST] - framed[:, sk.RIGHT_ELBOW]
    on_forearm = fingerless(come_take, "forearm").joints

    def cos(a, b):
        return np.sum(a * b, -1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)

    assert np.median(cos(framed[:, o + 9] - framed[:, o], knuckle)) > 0.95
    assert np.median(cos(on_forearm[:, o + 9] - on_forearm[:, o], arm)) > 0.95


def test_measured_is_the_take_itself_and_mixed_draws_from_the_seed(come_take):
    assert fingerless(come_take, "measured") is come_take
    picks = [pick_hands("mixed", s) for s in range(400)]
    assert pick_hands("mixed", 7) == pick_hands("mixed", 7)
    for name, weight in MIXED_WEIGHTS.items():
        assert abs(picks.count(name) / len(picks) - weight) < 0.08
    assert pick_hands("forearm", 3) == "forearm"
    with pytest.raises(ValueError, match="unknown source"):
        pick_hands("gloves", 0)
    with pytest.raises(ValueError, match="measured, forearm, hand-frame"):
        fingerless(come_take, "mixed")


def test_a_trackers_jitter_turns_the_arms_and_head_and_keeps_every_bone(come_take):
    from sim.motion.capture import tracker_jitter

    out = tracker_jitter(come_take, 4.0, seed=4)
    validate_recording(out)                                           # bones keep their lengths
    err = np.linalg.norm((out.joints - come_take.joints).astype(np.float64), axis=-1)
    assert 0.01 < np.median(err[:, sk.RIGHT_WRIST]) < 0.06            # a wrist off by centimetres
    assert np.median(err[:, sk.RIGHT_ELBOW]) < np.median(err[:, sk.RIGHT_WRIST])
    np.testing.assert_array_equal(err[:, [sk.LEFT_SHOULDER, sk.RIGHT_SHOULDER, sk.LEFT_HIP, 15, 16]], 0.0)
    hand = out.joints[:, sk.RIGHT_HAND].astype(np.float64)
    np.testing.assert_allclose(_shape(hand[0]), _shape(come_take.joints[0, sk.RIGHT_HAND].astype(np.float64)), atol=1e-5)
    lag = np.corrcoef(err[1:, sk.RIGHT_WRIST], err[:-1, sk.RIGHT_WRIST])[0, 1]
    assert lag > 0.5                                                  # the error persists over frames
    assert out.meta["tracker_jitter"]["sigma_deg"] == 4.0
    assert tracker_jitter(come_take, 0.0, seed=4) is come_take
    np.testing.assert_array_equal(tracker_jitter(come_take, 4.0, seed=4).joints, out.joints)   # seeded
