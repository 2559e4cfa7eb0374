"""Every gesture reaches its defining configuration, for several participants and takes."""

from __future__ import annotations

import numpy as np
import pytest

from sg.core import skeleton as sk
from sg.core.types import ALL_CLASSES
from sim.motion.gestures import GESTURE_SECONDS, GESTURES, GestureError, perform
from sim.motion.participants import Participant, make_pool
from sim.motion.recording import Recording, save_recording, validate_recording

LAB = make_pool("lab")
# Right- and left-handed people of different sizes and styles.
PEOPLE = [LAB[0], LAB[1], LAB[3], LAB[6], LAB[8], make_pool("live")[4]]
TAKES = (0, 1)
TREE_BONES = np.array([(5, 7), (7, 9), (6, 8), (8, 10), (11, 13), (13, 15), (12, 14), (14, 16), (11, 12)] + [
    (o + p, o + j) for o in (sk.LEFT_HAND_OFFSET, sk.RIGHT_HAND_OFFSET) for j, p in enumerate(sk.HAND21_PARENTS) if p >= 0])


def _takes(gesture: str) -> list[tuple[Participant, Recording]]:
    return [(p, perform(p, gesture, k)) for p in PEOPLE for k in TAKES]


def _phase(rec: Recording) -> np.ndarray:
    return rec.joints[rec.in_phase(rec.times)].astype(np.float64)


def _hand(joints: np.ndarray, side: str) -> np.ndarray:
    offset = sk.LEFT_HAND_OFFSET if side == "left" else sk.RIGHT_HAND_OFFSET
    return joints[..., offset:offset + 21, :]


def _palm_normal(hand: np.ndarray, side: str) -> np.ndarray:
    """Unit normal out of the palm, from wrist, index and pinky knuckles (mirror for the left hand)."""
    along = hand[..., 9, :] - hand[..., 0, :]
    along /= np.linalg.norm(along, axis=-1, keepdims=True)
    thumb = hand[..., 5, :] - hand[..., 17, :]
    thumb -= np.sum(thumb * along, -1, keepdims=True) * along
    thumb /= np.linalg.norm(thumb, axis=-1, keepdims=True)
    return np.cross(thumb, along) if side == "right" else np.cross(along, thumb)


def _index(side: str, left: int, right: int) -> int:
    return left if side == "left" else right


def _dominant_hz(signal: np.ndarray, fps: float) -> float:
    signal = signal - signal.mean()
    spectrum = np.abs(np.fft.rfft(signal * np.hanning(len(signal)), n=8 * len(signal)))
    freqs = np.fft.rfftfreq(8 * len(signal), 1.0 / fps)
    return float(freqs[np.argmax(spectrum)])


@pytest.mark.parametrize("gesture", GESTURES)
def test_every_take_is_valid_and_structured(gesture):
    for person, rec in _takes(gesture):
        validate_recording(rec, f"{person.participant_id}/{gesture}")
        assert rec.label == gesture and rec.participant == person.participant_id
        assert rec.phases.shape == (1, 2)
        seg = rec.meta["segments"]
        total = seg["retraction"][1] - seg["onset"][0]
        assert GESTURE_SECONDS[0] - 1e-3 <= total <= GESTURE_SECONDS[1] + 1e-3
        assert 0.5 < rec.phases[0, 0] and rec.duration > seg["retraction"][1] + 0.5   # idle lead-in and tail
        for key in ("generator", "seed", "stature_m", "handedness", "appearance"):
            assert key in rec.meta
        lengths = np.linalg.norm(rec.joints[:, TREE_BONES[:, 1]] - rec.joints[:, TREE_BONES[:, 0]], axis=-1)
        assert np.abs(lengths - lengths[0]).max() < 1e-3        # bone lengths constant within 1 mm
        first = rec.joints[0]
        np.testing.assert_allclose(0.5 * (first[15, :2] + first[16, :2]), 0.0, atol=1e-6)  # origin between the feet
        assert -1e-6 <= first[17:23, 2].min() and first[17:23, 2].max() < 0.03              # on the floor
        assert first[0, 0] > 0.5 * (first[3, 0] + first[4, 0])                              # facing +x


def test_gesture_vocabulary_is_the_class_list():
    assert GESTURES == ALL_CLASSES
    with pytest.raises(GestureError, match="unknown gesture 'dance'"):
        perform(LAB[0], "dance", 0)


def test_same_seed_gives_the_same_file_byte_for_byte(tmp_path):
    for gesture in ("wave", "occupied"):
        a = save_recording(tmp_path / "a.npz", perform(make_pool("lab")[2], gesture, 3)).read_bytes()
        b = save_recording(tmp_path / "b.npz", perform(make_pool("lab")[2], gesture, 3)).read_bytes()
        assert a == b


def test_takes_and_participants_differ():
    a, b = perform(LAB[0], "stop", 0), perform(LAB[0], "stop", 1)
    c = perform(LAB[1], "stop", 0)
    assert a.num_frames != b.num_frames or not np.allclose(a.joints, b.joints)
    assert not np.allclose(a.joints[:10], c.joints[:10])


def test_left_handers_use_the_left_hand_for_one_handed_gestures():
    lefty = next(p for p in LAB if p.handedness == "left")
    sides = [perform(lefty, g, k).meta["side"] for g in ("wave", "come", "stop", "scratch_head") for k in range(3)]
    assert sides.count("left") >= 9
    assert all(perform(lefty, "handshake", k).meta["side"] == "right" for k in range(3))   # by convention


def test_lead_in_is_still_idle():
    for person, rec in _takes("stop"):
        lead = rec.joints[: int(0.5 * rec.fps)]
        for wrist in (9, 10):
            assert np.linalg.norm(lead[:, wrist] - lead[0, wrist], axis=-1).max() < 0.04


def test_phone_call_hand_at_the_ear():
    for person, rec in _takes("phone_call"):
        side = rec.meta["side"]
        j = _phase(rec)
        ear = j[:, _index(side, 3, 4)]
        hand = _hand(j, side)
        if person.style["phone"] == "y_shape":   # thumb at the ear, little finger toward the mouth
            mouth = j[:, sk.FACE_OFFSET + 62]
            assert np.linalg.norm(hand[:, 4] - ear, axis=-1).max() < 0.05
            assert np.all(np.linalg.norm(hand[:, 20] - mouth, axis=-1) < np.linalg.norm(hand[:, 20] - ear, axis=-1))
            assert np.all(np.linalg.norm(hand[:, 20] - hand[:, 0], axis=-1) > np.linalg.norm(hand[:, 8] - hand[:, 0], axis=-1))
        else:
            assert np.linalg.norm(hand.mean(1) - ear, axis=-1).max() < 0.10


def test_salute_index_tip_at_the_brow_palm_down():
    for person, rec in _takes("salute"):
        j = _phase(rec)
        hand = _hand(j, "right")
        brow = j[:, sk.FACE_OFFSET + 17:sk.FACE_OFFSET + 22]             # the subject's right eyebrow
        assert np.linalg.norm(hand[:, None, 8] - brow, axis=-1).min(1).max() < 0.055
        assert np.all(np.linalg.norm(hand[:, 8] - hand[:, 0], axis=-1) > 0.8 * person.body().hand_length * 0.92)
        assert np.all(_palm_normal(hand, "right")[:, 2] < -0.3)
        assert np.all(j[:, 8, 2] > j[:, 6, 2] - 0.2)                     # elbow raised


def test_wave_oscillates_laterally_at_1_to_3_hz_palm_out():
    for person, rec in _takes("wave"):
        side = rec.meta["side"]
        a, b = rec.meta["segments"]["stroke"]
        stroke = rec.joints[(rec.times >= a) & (rec.times <= b)].astype(np.float64)
        wrist_y = stroke[:, _index(side, 9, 10), 1] - 0.5 * (stroke[:, 5, 1] + stroke[:, 6, 1])
        hand_y = _hand(stroke, side)[:, 12, 1] - 0.5 * (stroke[:, 5, 1] + stroke[:, 6, 1])
        assert 1.0 <= _dominant_hz(hand_y, rec.fps) <= 3.0
        assert np.ptp(wrist_y) > 0.01 and np.ptp(hand_y) > 0.04
        hand = _hand(stroke, side)
        assert np.all(hand[:, 12, 2] > stroke[:, _index(side, 5, 6), 2] + 0.1)             # hand raised ...
        assert np.all(stroke[:, _index(side, 9, 10), 2] > stroke[:, _index(side, 7, 8), 2])  # ... above the elbow
        assert np.median(_palm_normal(_hand(stroke, side), side)[:, 0]) > 0.5                # palm toward the viewer


def test_stop_arm_extended_palm_out_fingers_up():
    for person, rec in _takes("stop"):
        side = rec.meta["side"]
        j = _phase(rec)
        hand = _hand(j, side)
        reach = j[:, _index(side, 9, 10), 0] - j[:, _index(side, 5, 6), 0]
        assert np.all(reach > 0.45 * person.body().arm_length)
        assert np.all(hand[:, 12, 2] > hand[:, 0, 2] + 0.08)
        assert np.all(_palm_normal(hand, side)[:, 0] > 0.6)


def test_handshake_right_hand_forward_at_waist_palm_vertical():
    for person, rec in _takes("handshake"):
        j = _phase(rec)
        hand = _hand(j, "right")
        assert np.all(j[:, 10, 0] - j[:, 6, 0] > 0.4 * person.body().arm_length)
        hip, shoulder = j[:, 12, 2], j[:, 6, 2]
        assert np.all((j[:, 10, 2] > hip - 0.15) & (j[:, 10, 2] < 0.5 * (hip + shoulder)))
        normal = _palm_normal(hand, "right")
        assert np.all(np.abs(normal[:, 2]) < 0.5) and np.all(normal[:, 1] > 0.6)   # palm vertical, facing inward
        assert np.all(np.linalg.norm(hand[:, 12] - hand[:, 0], axis=-1) > 0.85 * person.body().hand_length)


def test_thumbs_up_thumb_above_curled_fingers():
    for person, rec in _takes("thumbs_up"):
        j = _phase(rec)
        sides = ["left", "right"] if person.style["thumbs"] == "two" else [rec.meta["side"]]
        for side in sides:
            hand = _hand(j, side)
            others = hand[:, [8, 12, 16, 20]]
            assert np.all(hand[:, 4, 2] > others[:, :, 2].max(1) + 0.02)
            curled = np.linalg.norm(others - hand[:, None, 0], axis=-1)
            assert np.all(curled < 0.6 * person.body().hand_length)
            assert np.all(hand[:, 0, 0] > j[:, _index(side, 5, 6), 0] + 0.1)   # in front of the chest


def test_come_beckons_repeatedly():
    for person, rec in _takes("come"):
        side = rec.meta["side"]
        a, b = rec.meta["segments"]["stroke"]
        stroke = rec.joints[(rec.times >= a) & (rec.times <= b)].astype(np.float64)
        hand = _hand(stroke, side)
        tip_to_shoulder = np.linalg.norm(hand[:, 8] - stroke[:, _index(side, 5, 6)], axis=-1)
        assert np.ptp(tip_to_shoulder) > 0.03
        assert 0.7 <= _dominant_hz(tip_to_shoulder, rec.fps) <= 2.5
        assert np.all(hand[:, 0, 0] > stroke[:, _index(side, 5, 6), 0] + 0.04)   # hand held out in front


def test_occupied_both_hands_busy_in_front_head_down():
    for person, rec in _takes("occupied"):
        j = _phase(rec)
        mid_shoulder = 0.5 * (j[:, 5] + j[:, 6])
        for wrist, hip in ((9, 11), (10, 12)):
            assert np.all(j[:, wrist, 0] > mid_shoulder[:, 0] + 0.1)
            assert np.all((j[:, wrist, 2] > j[:, hip, 2]) & (j[:, wrist, 2] < mid_shoulder[:, 2]))
        first = rec.joints[0].astype(np.float64)
        drop_before = first[0, 2] - 0.5 * (first[3, 2] + first[4, 2])
        drop_during = j[:, 0, 2] - 0.5 * (j[:, 3, 2] + j[:, 4, 2])
        assert np.all(drop_during < drop_before - 0.02)


def test_scratch_head_fingers_on_the_head_flexing():
    for person, rec in _takes("scratch_head"):
        side = rec.meta["side"]
        j = _phase(rec)
        hand = _hand(j, side)
        scale = person.body().head_scale
        centre = 0.5 * (j[:, 3] + j[:, 4]) + np.array([0.0, 0.0, 0.05 * scale])
        assert np.linalg.norm(hand[:, 12] - centre, axis=-1).max() < 0.17 * scale
        assert np.all(j[:, _index(side, 9, 10), 2] > j[:, _index(side, 5, 6), 2])
        flex = np.linalg.norm(hand[:, 12] - hand[:, 9], axis=-1)
        assert np.std(flex) > 0.002


def test_idle_is_micro_motion_only():
    for person, rec in _takes("idle"):
        j = rec.joints.astype(np.float64)
        for wrist in (9, 10):
            assert np.linalg.norm(j[:, wrist] - j[:, wrist].mean(0), axis=-1).max() < 0.08   # sway, weight shifts
        assert np.all(j[:, 9:11, 2] < j[:, 5:7, 2].min(1, keepdims=True))
        head = j[:, 0]
        assert 0.0005 < np.linalg.norm(head - head.mean(0), axis=-1).mean() < 0.05   # alive, not frozen


def test_frame_rate_changes_sampling_not_motion():
    person = LAB[4]
    slow, fast = perform(person, "wave", 2, fps=30.0), perform(person, "wave", 2, fps=60.0)
    assert fast.fps == 60.0 and abs(fast.duration - slow.duration) < 0.05
    np.testing.assert_allclose(fast.phases, slow.phases, atol=1e-6)
    np.testing.assert_allclose(fast.joints[::2][:slow.num_frames], slow.joints[:fast.joints[::2].shape[0]], atol=2e-3)


def test_lead_in_and_tail_lengths_follow_the_arguments():
    short = perform(LAB[2], "salute", 0, lead_in_s=0.0, tail_s=0.0)
    long = perform(LAB[2], "salute", 0, lead_in_s=2.0, tail_s=2.0)
    assert short.meta["segments"]["onset"][0] == 0.0
    assert long.meta["segments"]["onset"][0] >= 1.6 and long.duration > short.duration + 3.0
    with pytest.raises(GestureError, match="lead_in_s"):
        perform(LAB[2], "salute", 0, lead_in_s=-1.0)


@pytest.mark.parametrize("gesture", ["salute", "wave", "thumbs_up"])
def test_sustain_keeps_the_gesture_up_longer_and_leaves_the_lab_take_alone(gesture):
    person = LAB[0]
    lab, same, held = perform(person, gesture, 1), perform(person, gesture, 1, sustain_s=0.0), perform(person, gesture, 1, sustain_s=1.2)
    np.testing.assert_array_equal(lab.joints, same.joints)

    def span(rec):
        seg = rec.meta["segments"]
        return seg["retraction"][1] - seg["onset"][0]

    assert span(held) == pytest.approx(span(lab) + 1.2, abs=0.02)
    validate_recording(held)
    with pytest.raises(GestureError, match="sustain_s"):
        perform(person, gesture, 1, sustain_s=-0.5)
