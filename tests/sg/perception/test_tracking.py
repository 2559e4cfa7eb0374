"""BotSortTracker: ids stay with people, bad boxes are dropped, camera motion is compensated."""

import cv2
import numpy as np
import pytest

from sg.core.interfaces import Tracker
from sg.core.types import Detections, Frame
from sg.perception.tracking import BotSortTracker, TrackerConfig, clean_detections

W, H = 640, 480


def _texture(seed=0, width=W + 400):
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 255, (H, width, 3), dtype=np.uint8)
    return cv2.GaussianBlur(img, (7, 7), 2)


def _frame(i, image=None, t=None):
    return Frame(image if image is not None else np.zeros((H, W, 3), np.uint8), t=i / 30 if t is None else t, index=i)


def _dets(*boxes, score=0.9):
    return Detections(np.asarray(boxes, np.float32).reshape(-1, 4), np.full(len(boxes), score, np.float32))


def test_implements_the_tracker_protocol():
    assert isinstance(BotSortTracker(), Tracker)


def test_two_people_crossing_the_image_keep_their_ids():
    tracker = BotSortTracker()
    history = []
    for i in range(45):
        a = [100 + 3 * i, 100, 180 + 3 * i, 400]
        b = [500 - 3 * i, 120, 560 - 3 * i, 380]
        tracks = tracker.update(_dets(a, b), _frame(i))
        history.append({tuple(np.round(t.xyxy[:2])): t.track_id for t in tracks})
    first, last = history[0], history[-1]
    assert sorted(first.values()) == [0, 1]
    assert first[(100.0, 100.0)] == last[(232.0, 100.0)]
    assert first[(500.0, 120.0)] == last[(368.0, 120.0)]


def test_tracks_carry_this_frames_box_and_score():
    tracker = BotSortTracker()
    tracker.update(_dets([10, 20, 110, 320]), _frame(0))
    (track,) = tracker.update(_dets([12, 20, 112, 320], score=0.8), _frame(1))
    np.testing.assert_allclose(track.xyxy, [12, 20, 112, 320])
    assert track.score == pytest.approx(0.8)
    assert track.xyxy.dtype == np.float32


def test_invalid_boxes_are_dropped_not_raised():
    tracker = BotSortTracker()
    bad = Detections(np.float32([[np.nan, 0, 10, 10], [50, 50, 50, 90], [100, 100, 200, 400]]), np.float32([0.9, 0.9, 0.9]))
    tracks = tracker.update(bad, _frame(0))
    assert len(tracks) == 1
    np.testing.assert_allclose(tracks[0].xyxy, [100, 100, 200, 400])


def test_clean_detections_clips_to_the_image_and_checks_lengths():
    out = clean_detections(_dets([-20, -5, 700, 500]), (W, H))
    np.testing.assert_allclose(out.xyxy, [[0, 0, W, H]])
    with pytest.raises(ValueError, match="scores"):
        clean_detections(Detections(np.zeros((2, 4), np.float32), np.zeros(1, np.float32)))


def test_frozen_or_backwards_frames_return_the_last_tracks():
    tracker = BotSortTracker()
    tracker.update(_dets([100, 100, 200, 400]), _frame(0))
    before = tracker.update(_dets([102, 100, 202, 400]), _frame(1))
    frozen = tracker.update(_dets(), _frame(1))  # same timestamp again, even with no detections
    backwards = tracker.update(_dets(), _frame(0))
    assert [t.track_id for t in frozen] == [t.track_id for t in before] == [t.track_id for t in backwards]


def test_a_short_detector_miss_and_dropped_frames_keep_the_id():
    tracker = BotSortTracker()
    ids = []
    for i in range(40):
        if 15 <= i < 20:  # detector misses the person for 5 frames
            tracker.update(_dets(), _frame(i))
            continue
        if i in (25, 26, 27):  # camera drops three frames: no call at all
            continue
        x = 100 + 2 * i
        ids += [t.track_id for t in tracker.update(_dets([x, 100, x + 90, 400]), _frame(i))]
    assert set(ids) == {0}


def test_reset_restarts_ids():
    tracker = BotSortTracker()
    tracker.update(_dets([100, 100, 200, 400]), _frame(0))
    tracker.reset()
    (track,) = tracker.update(_dets([300, 100, 400, 400]), _frame(0))
    assert track.track_id == 0


@pytest.mark.parametrize("cmc, same_id", [(True, True), (False, False)])
def test_camera_pan_is_compensated_from_the_frame(cmc, same_id):
    """A sudden 70 px head pan shifts the whole image; only CMC keeps the person's id."""
    texture = _texture()
    tracker = BotSortTracker(TrackerConfig(enable_cmc=cmc))
    ids = []
    for i in range(14):
        shift = 0 if i < 10 else 70
        image = np.ascontiguousarray(texture[:, 200 - shift:200 - shift + W])
        box = [300 + shift, 100, 400 + shift, 400]
        ids.append({t.track_id for t in tracker.update(_dets(box), _frame(i, image))})
    assert ids[0] == {0}
    assert (ids[-1] == {0}) is same_id


def test_config_is_validated():
    with pytest.raises(ValueError, match="cmc_method"):
        TrackerConfig(cmc_method="magic")
    with pytest.raises(ValueError, match="frame_rate"):
        TrackerConfig(frame_rate=0)


def test_a_person_scored_low_by_the_detector_is_still_tracked():
    """A person seen from the side scores around 0.5; they must still become a track, and stay one
    while their score wobbles below it."""
    tracker = BotSortTracker()
    scores = [0.52, 0.51, 0.53, 0.45, 0.3, 0.52]
    ids = [t.track_id for i, s in enumerate(scores) for t in tracker.update(_dets([200, 80, 300, 460], score=s), _frame(i))]
    assert ids == [0] * len(scores)


def test_a_steady_low_score_false_positive_never_becomes_a_track():
    tracker = BotSortTracker()
    seen = set()
    for i in range(30):
        seen |= {t.track_id for t in tracker.update(_dets([20, 20, 60, 60], score=0.45), _frame(i))}
    assert seen == set()


def test_a_box_that_flickers_for_one_frame_never_becomes_a_track():
    tracker = BotSortTracker()
    person = [200, 80, 300, 460]
    seen = set()
    for i in range(30):
        boxes = [person] + ([[20 + 17 * i, 50, 120 + 17 * i, 300]] if i % 3 == 1 else [])
        seen |= {t.track_id for t in tracker.update(_dets(*boxes, score=0.6), _frame(i))}
    assert seen == {0}
