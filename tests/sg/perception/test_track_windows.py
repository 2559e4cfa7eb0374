"""TrackWindows: 16-frame windows every 8 frames, staggered (or aligned) across tracks, gaps marked as unobserved."""

import numpy as np
import pytest

from sg.core.skeleton import HRI_LAYOUT, NTU_LAYOUT
from sg.core.types import PersonPose
from sg.perception.track_windows import TrackWindows, WindowConfig

FPS = 30.0


def _pose(tid, value=1.0, conf=0.9, face=(0.0, 0.0, 0.8)):
    kp = np.zeros((133, 3), np.float32)
    kp[:, 0], kp[:, 1], kp[:, 2] = value, 2 * value, conf
    return PersonPose(tid, kp, np.float32(face), np.float32([0, 0, 10, 10]), 2.0)


def _run(windows, frames, present):
    """Push ``frames`` frames; ``present(i)`` gives the track ids seen in frame i; returns {frame: windows}."""
    out = {}
    for i in range(frames):
        ws = windows.push(i / FPS, [_pose(tid, value=i) for tid in present(i)])
        if ws:
            out[i] = ws
    return out


def test_first_window_after_16_frames_then_every_8():
    out = _run(TrackWindows(), 50, lambda i: [3])
    assert sorted(out) == [16, 24, 32, 40, 48]
    w = out[16][0]
    assert w.track_id == 3 and w.t_end == pytest.approx(16 / FPS)
    assert w.body.shape == (16, 11, 3) and w.hands.shape == (16, 42, 3) and w.face.shape == (16, 3)
    np.testing.assert_allclose(w.body[:, 0, 0], np.arange(1, 17))  # the last 16 frames, oldest first
    np.testing.assert_allclose(out[24][0].body[:, 0, 0], np.arange(9, 25))


def test_the_layout_decides_the_body_joints():
    w = _run(TrackWindows(WindowConfig(layout=NTU_LAYOUT)), 17, lambda i: [0])[16][0]
    assert w.body.shape == (16, 17, 3)
    assert HRI_LAYOUT.body.num_joints == 11


def _three_tracks(config):
    out = _run(TrackWindows(config), 60, lambda i: [0] + ([1] if i >= 5 else []) + ([2] if i >= 11 else []))
    return {frame: [w.track_id for w in ws] for frame, ws in out.items()}


def test_aligned_tracks_that_appear_at_different_times_are_classified_on_the_same_frames():
    got = _three_tracks(WindowConfig(schedule="aligned"))
    assert got == {16: [0], 24: [0, 1], 32: [0, 1, 2], 40: [0, 1, 2], 48: [0, 1, 2], 56: [0, 1, 2]}


def test_staggered_tracks_take_spread_phases_so_each_frame_classifies_one_window():
    got = _three_tracks(WindowConfig())
    # phases 0, 4 and 2 (farthest from those taken); every track still classified every 8 frames
    assert got == {16: [0], 24: [0], 32: [0], 40: [0], 48: [0], 56: [0],
                   20: [1], 28: [1], 36: [1], 44: [1], 52: [1],
                   30: [2], 38: [2], 46: [2], 54: [2]}
    assert max(len(ids) for ids in got.values()) == 1


def test_more_tracks_than_the_stride_share_phases_and_are_classified_together():
    out = _run(TrackWindows(WindowConfig(stride=2, window=4)), 12, lambda i: [0, 1, 2])
    got = {frame: [w.track_id for w in ws] for frame, ws in out.items()}
    assert got == {3: [1], 4: [0, 2], 5: [1], 6: [0, 2], 7: [1], 8: [0, 2], 9: [1], 10: [0, 2], 11: [1]}


def test_a_bad_schedule_is_refused_by_name():
    with pytest.raises(ValueError, match="WindowConfig.schedule"):
        WindowConfig(schedule="round-robin")


def test_missed_frames_enter_as_zero_confidence_copies():
    out = _run(TrackWindows(), 17, lambda i: [] if i in (10, 11) else [0])
    w = out[16][0]
    conf = w.body[:, 0, 2]  # frames 1..16
    np.testing.assert_allclose(conf[[9, 10]], 0.0)  # frames 10 and 11
    assert np.all(conf[np.r_[0:9, 11:16]] > 0)
    np.testing.assert_allclose(w.body[10, 0, :2], [9, 18])  # the last seen coordinates are kept
    np.testing.assert_allclose(w.face[[9, 10], 2], 0.0)


def test_dropped_camera_frames_are_counted_from_timestamps():
    windows = TrackWindows()
    times = [i for i in range(20) if i not in (12, 13, 14)]  # the camera delivered nothing for 3 periods
    results = {i: windows.push(i / FPS, [_pose(0, value=i)]) for i in times}
    w = results[16][0]
    assert w.body.shape[0] == 16
    np.testing.assert_allclose(w.body[-5:-2, 0, 2], 0.0)  # periods 12, 13, 14
    np.testing.assert_allclose(w.body[-1, 0, 0], 16)


def test_a_frozen_clock_adds_nothing():
    windows = TrackWindows()
    for i in range(10):
        windows.push(i / FPS, [_pose(0, value=i)])
    assert windows.push(9 / FPS, [_pose(0, value=99)]) == []
    out = {i: windows.push(i / FPS, [_pose(0, value=i)]) for i in range(10, 17)}
    assert 99 not in out[16][0].body[:, 0, 0]


def test_a_long_absence_restarts_the_buffer():
    out = _run(TrackWindows(WindowConfig(max_gap_s=0.5)), 70, lambda i: [] if 20 <= i < 40 else [0])
    frames = sorted(out)
    assert 40 not in frames and 48 not in frames  # the buffer restarted at frame 40
    assert frames == [16, 56, 64]
    assert np.all(out[56][0].body[:, 0, 2] > 0)


def test_all_zero_confidence_is_not_classified():
    windows = TrackWindows()
    results = [windows.push(i / FPS, [_pose(0, conf=0.0)]) for i in range(40)]
    assert all(r == [] for r in results)


def test_non_finite_values_are_sanitised():
    windows = TrackWindows()
    bad = _pose(0)
    bad.keypoints[5] = [np.nan, np.inf, 2.0]
    bad.face[:] = [np.nan, 0.0, 7.0]
    for i in range(17):
        ws = windows.push(i / FPS, [bad])
    w = ws[0]
    assert np.all(np.isfinite(w.body)) and np.all(np.isfinite(w.face))
    assert w.body[..., 2].max() <= 1.0 and w.face[:, 2].max() <= 1.0


def test_bad_pose_shapes_name_the_field():
    windows = TrackWindows()
    pose = PersonPose(0, np.zeros((17, 3), np.float32), np.zeros(3, np.float32), np.zeros(4, np.float32))
    with pytest.raises(ValueError, match="PersonPose.keypoints"):
        windows.push(0.0, [pose])
    with pytest.raises(ValueError, match="twice"):
        windows.push(0.0, [_pose(1), _pose(1)])


def test_forget_and_reset():
    windows = TrackWindows()
    _run(windows, 5, lambda i: [0, 1])
    windows.forget(0)
    assert windows.track_ids == (1,)
    windows.reset()
    assert len(windows) == 0


def test_config_is_validated():
    with pytest.raises(ValueError, match="stride"):
        WindowConfig(stride=0)
