"""FacePresence: EMA with hysteresis (on above 0.6, off below 0.4), frontal faces only."""

import numpy as np
import pytest

from sg.perception.face_presence import FacePresence, FacePresenceConfig, face_evidence

DT = 1 / 30


def _feed(fp, values, t0=0.0, tid=0, yaw=0.0):
    states = []
    for i, v in enumerate(values):
        states.append(fp.update(tid, (yaw, 0.0, v), t0 + i * DT))
    return states


def test_a_new_track_starts_absent_and_turns_on_after_the_ema_passes_0_6():
    fp = FacePresence()
    states = _feed(fp, [1.0] * 30)
    assert not states[0]
    first_on = states.index(True)
    assert 0 < first_on < 15
    assert fp.score(0) > 0.6


def test_hysteresis_holds_the_state_between_0_4_and_0_6():
    fp = FacePresence()
    _feed(fp, [1.0] * 30)
    assert all(_feed(fp, [0.5] * 60, t0=1.0))        # on stays on at 0.5
    fp2 = FacePresence()
    assert not any(_feed(fp2, [0.5] * 60))           # off stays off at 0.5
    assert _feed(fp, [0.0] * 60, t0=3.0)[-1] is False
    assert fp.score(0) < 0.4


def test_one_bad_frame_does_not_flip_presence():
    fp = FacePresence()
    _feed(fp, [1.0] * 30)
    assert all(_feed(fp, [0.0, 1.0, 1.0, 0.0, 1.0], t0=1.0))


def test_a_face_turned_away_counts_as_absent():
    assert face_evidence((0.9, 0.0, 1.0), max_abs_yaw=0.6) == 0.0
    assert face_evidence((-0.3, 0.0, 0.8), max_abs_yaw=0.6) == pytest.approx(0.8)
    assert face_evidence((np.nan, 0.0, 0.8), max_abs_yaw=0.6) == 0.0
    fp = FacePresence()
    assert not any(_feed(fp, [1.0] * 60, yaw=1.0))


def test_dropped_frames_weigh_by_elapsed_time():
    dense, sparse = FacePresence(), FacePresence()
    _feed(dense, [1.0] * 9)
    for i in (0, 4, 8):  # same span of time, two thirds of the frames dropped
        sparse.update(0, (0.0, 0.0, 1.0), i * DT)
    assert sparse.score(0) == pytest.approx(dense.score(0), abs=0.08)


def test_repeated_timestamps_add_no_evidence():
    fp = FacePresence()
    _feed(fp, [1.0] * 5)
    score = fp.score(0)
    fp.update(0, (0.0, 0.0, 0.0), 4 * DT)
    assert fp.score(0) == score


def test_tracks_are_independent_and_forgettable():
    fp = FacePresence()
    _feed(fp, [1.0] * 30, tid=1)
    _feed(fp, [0.0] * 30, tid=2)
    assert fp.present(1) and not fp.present(2)
    fp.forget(1)
    assert not fp.present(1) and fp.score(1) == 0.0
    fp.reset()
    assert fp.score(2) == 0.0


def test_config_is_validated():
    with pytest.raises(ValueError, match="off_threshold"):
        FacePresenceConfig(on_threshold=0.3, off_threshold=0.5)
    with pytest.raises(ValueError, match="time_constant_s"):
        FacePresenceConfig(time_constant_s=0)
