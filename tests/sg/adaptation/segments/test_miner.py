"""SegmentMiner (contract E): uncertain windows of a track merge while they overlap; clips carry pre/post roll."""

from __future__ import annotations

import errno

import numpy as np
import pytest

from sg.adaptation.segments import store as store_mod
from sg.adaptation.segments.miner import SegmentMiner
from sg.adaptation.segments.store import SegmentStore
from sg.core.types import Frame, Prediction, Window

FPS = 30.0
T, STRIDE = 16, 8
CLASSES = ("come", "wave", "stop")


def frame(i: int) -> Frame:
    return Frame(rgb=np.full((48, 64, 3), i % 256, np.uint8), t=i / FPS, index=i)


def window(track: int, end_frame: int) -> Window:
    """A window whose body x-coordinate encodes the frame index, so merging can be checked."""
    idx = np.arange(end_frame - T + 1, end_frame + 1, dtype=np.float32)
    body = np.zeros((T, 11, 3), np.float32)
    body[..., 0] = idx[:, None]
    body[..., 2] = 1.0
    hands = np.full((T, 42, 3), 0.5, np.float32)
    face = np.zeros((T, 3), np.float32)
    return Window(track_id=track, body=body, hands=hands, face=face, t_end=end_frame / FPS, image_size=(64, 48))


def prediction(track: int, end_frame: int, u: float, label: str = "wave") -> Prediction:
    p = np.array([0.2, 0.6, 0.2], np.float32) if label == "wave" else np.array([0.6, 0.2, 0.2], np.float32)
    return Prediction(track_id=track, classes=CLASSES, fused=p, body=p, hand=p, u=u, u_terms=(u, u / 2, 0.1),
                      t=end_frame / FPS)


def run(miner: SegmentMiner, n_frames: int, uncertain: dict[int, list[tuple[int, int]]], u_fn=None) -> None:
    """Step n frames; every STRIDE frames each track gets a window, uncertain inside its frame ranges."""
    for i in range(n_frames):
        miner.add_frame(frame(i))
        if i >= T - 1 and (i - (T - 1)) % STRIDE == 0:
            for track, ranges in uncertain.items():
                hot = any(a <= i <= b for a, b in ranges)
                u = (u_fn(i) if u_fn else 0.5) if hot else 0.1
                miner.observe(window(track, i), prediction(track, i, u, "wave" if i % 16 else "come"))


def test_overlapping_uncertain_windows_merge_into_one_segment_per_track(tmp_path):
    store = SegmentStore(tmp_path / "st")
    miner = SegmentMiner(store, threshold=0.3, clip_fps=FPS, pre_roll_s=0.5, model_version="v1", session="sess")
    # Track 1 uncertain for windows ending at frames 31..63 (5 windows: 31, 39, 47, 55, 63); track 2 at 95 only.
    run(miner, 150, {1: [(31, 63)], 2: [(95, 95)]}, u_fn=lambda i: 0.3 + i / 1000)
    assert miner.flush() == []  # both closed on their own once no later window could overlap
    recs = sorted(miner.records, key=lambda r: r.track_id)
    assert [r.track_id for r in recs] == [1, 2]
    r1 = recs[0]
    # Skeleton: every frame of the clip span that some window of the track covered, once each, in order:
    # the clip starts 0.5 s (15 frames) before frame 16; the last window seen before the segment closed
    # (at frame 63 + 16) ends at frame 71.
    seg = store.load(r1.segment_id)
    np.testing.assert_array_equal(seg.body[:, 0, 0], np.arange(1, 72))
    np.testing.assert_allclose(seg.frames_t, np.arange(1, 72) / FPS, atol=1e-9)
    assert r1.t_start == pytest.approx(16 / FPS) and r1.t_end == pytest.approx(63 / FPS)
    assert len(r1.predictions) == 5 and r1.model_version == "v1" and r1.session == "sess"
    assert r1.u == pytest.approx(0.3 + 63 / 1000)  # max over merged windows, with that window's terms
    assert r1.u_terms[0] == pytest.approx(r1.u)
    assert len(seg.meta["windows"]) == 5 and seg.meta["classes"] == list(CLASSES)
    # Clip: from 0.5 s before the first window frame to at least 0.5 s after the last.
    frames, times = store.read_clip(r1.segment_id)
    assert times[0] == pytest.approx(16 / FPS - 0.5, abs=1e-6)
    assert times[-1] >= 63 / FPS + 0.5 - 1e-6
    assert frames.shape[1:] == (48, 64, 3) and len(frames) == len(times)
    np.testing.assert_allclose(np.diff(times), 1 / FPS, atol=1e-6)
    assert abs(int(frames[0, 10, 10, 0]) - 1) <= 3  # first clip frame is camera frame 1 (= 16 - 15)
    s = miner.stats
    assert (s.windows_mined, s.segments_written, s.write_failures) == (6, 2, 0)
    assert s.windows_seen == 2 * len(range(T - 1, 150, STRIDE))


def test_non_overlapping_bursts_make_separate_segments_and_flush_closes_open_ones(tmp_path):
    store = SegmentStore(tmp_path / "st")
    miner = SegmentMiner(store, clip_fps=FPS, session="s")
    # Windows ending at 31 and 79 do not overlap (79 - 15 = 64 > 31); one at 143 is still open at the end.
    run(miner, 145, {4: [(31, 31), (79, 79), (143, 143)]})
    assert len(miner.records) == 2
    flushed = miner.flush(now=144 / FPS)
    assert len(flushed) == 1 and flushed[0].t_end == pytest.approx(143 / FPS)
    # Each skeleton spans its clip: 15 pre-roll frames + the window + the windows seen before closing.
    assert [store.load(r.segment_id).body.shape[0] for r in miner.records] == [39, 39, 31]
    assert [r.t_end - r.t_start for r in miner.records] == pytest.approx([15 / FPS] * 3)  # the uncertain span
    assert len({r.segment_id for r in miner.records}) == 3
    assert all(r.ok for r in store.records())


def test_windows_at_or_below_threshold_are_not_mined(tmp_path):
    store = SegmentStore(tmp_path / "st")
    miner = SegmentMiner(store, threshold=0.3, clip_fps=FPS)
    run(miner, 100, {1: [(0, 100)]}, u_fn=lambda i: 0.3)  # u == threshold: not "u > 0.3"
    miner.close()
    assert store.records() == [] and miner.stats.windows_mined == 0


def test_clip_fps_decimates_a_faster_camera(tmp_path):
    store = SegmentStore(tmp_path / "st")
    miner = SegmentMiner(store, clip_fps=FPS / 2, pre_roll_s=0.0, post_roll_s=0.0, session="s")
    run(miner, 60, {1: [(31, 31)]})
    miner.flush()
    _, times = store.read_clip(miner.records[0].segment_id)
    np.testing.assert_allclose(np.diff(times), 2 / FPS, atol=1e-6)


def test_full_disk_is_counted_and_mining_continues(tmp_path, monkeypatch):
    store = SegmentStore(tmp_path / "st")
    miner = SegmentMiner(store, clip_fps=FPS, session="s")
    real = store_mod._fsync

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(store_mod, "_fsync", full)
    run(miner, 60, {1: [(31, 31)]})
    miner.flush()
    assert miner.stats.write_failures == 1 and store.records() == [] and store.orphans() == []
    monkeypatch.setattr(store_mod, "_fsync", real)
    for i in range(60, 130):
        miner.add_frame(frame(i))
        if i == 111:
            miner.observe(window(1, i), prediction(1, i, 0.9))
    miner.flush()
    assert len(store.records()) == 1 and store.records()[0].ok


def test_mismatched_window_and_prediction_are_refused(tmp_path):
    miner = SegmentMiner(SegmentStore(tmp_path / "st"))
    with pytest.raises(ValueError, match="track"):
        miner.observe(window(1, 20), prediction(2, 20, 0.9))


def test_a_clock_reset_closes_open_segments_instead_of_dropping_frames(tmp_path):
    store = SegmentStore(tmp_path / "st")
    miner = SegmentMiner(store, clip_fps=FPS, session="s")
    run(miner, 40, {1: [(31, 31)]})
    assert miner.records == []  # still open
    run(miner, 40, {1: [(31, 31)]})  # the sim was reset: time starts again at 0
    miner.flush()
    assert len(miner.records) == 2 and all(r.ok for r in store.records())


def test_frames_are_copied_so_a_reused_camera_buffer_does_not_change_the_clip(tmp_path):
    store = SegmentStore(tmp_path / "st")
    miner = SegmentMiner(store, clip_fps=FPS, pre_roll_s=0.0, post_roll_s=0.0, session="s")
    buffer = np.zeros((48, 64, 3), np.uint8)
    for i in range(40):
        buffer[:] = 10 * i if i < 20 else 0  # the camera overwrites one array in place
        miner.add_frame(Frame(rgb=buffer, t=i / FPS, index=i, depth=np.ones((48, 64), np.float32)))
        if i == 19:
            miner.observe(window(1, 19), prediction(1, 19, 0.9))
    miner.flush()
    frames, _ = store.read_clip(miner.records[0].segment_id)
    # Frames 4..19 as they were captured (40, 50, ... 190), not all as the buffer was when the segment opened.
    np.testing.assert_allclose(frames[:16, :, :, 0].mean(axis=(1, 2)), 10.0 * np.arange(4, 20), atol=4)


def test_merge_gap_bridges_one_confident_window(tmp_path):
    # Uncertain windows end at frames 31 and 47 (the one at 39 is confident): they touch but do not overlap.
    strict = SegmentMiner(SegmentStore(tmp_path / "a"), clip_fps=FPS, session="s")
    run(strict, 100, {1: [(31, 31), (47, 47)]})
    strict.flush()
    assert len(strict.records) == 2
    bridged = SegmentMiner(SegmentStore(tmp_path / "b"), clip_fps=FPS, session="s", merge_gap_s=0.3)
    run(bridged, 100, {1: [(31, 31), (47, 47)]})
    bridged.flush()
    assert len(bridged.records) == 1 and len(bridged.records[0].predictions) == 2
    assert bridged.records[0].t_start == pytest.approx(16 / FPS) and bridged.records[0].t_end == pytest.approx(47 / FPS)
