"""OracleLabeler: ground-truth splits with boundary jitter and a configurable wrong-label rate."""

from __future__ import annotations

import numpy as np
import pytest

from sg.adaptation.labeling.base import LabelingError, label_store
from sg.adaptation.labeling.oracle import GroundTruth, OracleConfig, OracleLabeler
from sg.adaptation.segments.store import SegmentStore
from sg.core.types import ALL_CLASSES, Segment


def segment(segment_id: str, t0: float, t1: float, session: str = "s1", track: int = 2, clip=None) -> Segment:
    n = max(2, int(round((t1 - t0) * 10)) + 1)
    meta = {"session": session}
    if clip:
        meta.update(clip_t0=clip[0], clip_t1=clip[1])
    z = np.zeros
    return Segment(segment_id, track, t0, t1, z((n, 11, 3), np.float32), z((n, 42, 3), np.float32), z((n, 3), np.float32),
                   np.linspace(t0, t1, n), "v", ("idle",), 0.5, (0.5, 0.1, 0.1), meta=meta)


TIMELINE = [(0.0, 4.0, "idle"), (4.0, 8.5, "handshake"), (8.5, 10.0, "wave"), (10.0, 20.0, "salute")]


def test_exact_split_without_noise_clipped_to_the_video_span():
    gt = GroundTruth({"s1": TIMELINE})
    lab = OracleLabeler(gt, OracleConfig(wrong_label_rate=0.0, boundary_jitter_s=0.0))
    clips = lab.label(segment("a", 3.0, 11.0, clip=(2.5, 11.5)))
    assert [(c.t_start, c.t_end, c.label) for c in clips] == [
        (2.5, 4.0, "idle"), (4.0, 8.5, "handshake"), (8.5, 10.0, "wave"), (10.0, 11.5, "salute")]
    assert all(c.segment_id == "a" and c.source.startswith("oracle(") for c in clips)


def test_lookup_order_segment_then_session_track_then_session():
    gt = GroundTruth({"x": [(0, 10, "stop")], "s1/2": [(0, 10, "come")], "s1": [(0, 10, "wave")]})
    lab = OracleLabeler(gt, OracleConfig(wrong_label_rate=0.0, boundary_jitter_s=0.0))
    assert lab.label(segment("x", 1, 5))[0].label == "stop"
    assert lab.label(segment("y", 1, 5))[0].label == "come"
    assert lab.label(segment("y", 1, 5, track=7))[0].label == "wave"
    with pytest.raises(LabelingError, match="no ground-truth timeline"):
        lab.label(segment("z", 1, 5, session="other"))
    with pytest.raises(LabelingError, match=r"ground truth 'bad'\[0\]"):
        GroundTruth({"bad": [(3.0, 1.0, "wave")]})


def test_wrong_label_rate_and_jitter_match_the_configuration():
    timeline = [(10.0 * i, 10.0 * i + 10.0, ALL_CLASSES[i % 10]) for i in range(4000)]
    gt = GroundTruth({"s1": timeline})
    lab = OracleLabeler(gt, OracleConfig(wrong_label_rate=0.056, boundary_jitter_s=0.3, seed=7))
    clips = lab.label(segment("long", 0.0, 40000.0))
    assert len(clips) == 4000
    wrong = np.mean([c.label != iv[2] for c, iv in zip(clips, timeline)])  # clip i comes from interval i
    assert 0.045 < wrong < 0.067  # 4000 draws: 5.6% +- 3 sigma
    starts = np.array([c.t_start for c in clips[1:]]) - 10.0 * np.arange(1, 4000)
    assert abs(starts.mean()) < 0.03 and 0.27 < starts.std() < 0.33
    assert all(c.label in ALL_CLASSES for c in clips)


def test_same_seed_same_clips_whatever_the_order():
    gt = GroundTruth({"s1": TIMELINE})
    cfg = OracleConfig(wrong_label_rate=0.5, boundary_jitter_s=0.5, seed=3)
    a, b = segment("a", 0, 12), segment("b", 5, 20)
    first = OracleLabeler(gt, cfg).label(a) + OracleLabeler(gt, cfg).label(b)
    second = OracleLabeler(gt, cfg).label(b)
    second = OracleLabeler(gt, cfg).label(a) + second
    assert first == second
    other_seed = OracleConfig(wrong_label_rate=0.5, boundary_jitter_s=0.5, seed=4)
    assert OracleLabeler(gt, other_seed).label(a) != OracleLabeler(gt, cfg).label(a)


def test_label_store_applies_the_three_second_rule(tmp_path):
    store = SegmentStore(tmp_path / "st")
    seg = segment("s1_a", 0.0, 20.0)
    frames = [np.zeros((8, 8, 3), np.uint8)] * 3
    store.add(seg, frames, [0.0, 10.0, 20.0], 1.0)
    lab = OracleLabeler(GroundTruth({"s1": TIMELINE}), OracleConfig(wrong_label_rate=0.0, boundary_jitter_s=0.0))
    summary = label_store(store, lab)
    assert (summary.segments, summary.clips, summary.kept) == (1, 4, 3)  # "wave" lasts 1.5 s
    assert [r.label for r in store.labels(kept=False)] == ["wave"]
    assert label_store(store, lab).segments == 0  # already labelled: skipped unless relabel


def test_ground_truth_file_round_trip(tmp_path):
    gt = GroundTruth({"s1": TIMELINE})
    gt.save(tmp_path / "gt.json")
    assert GroundTruth.load(tmp_path / "gt.json").timelines["s1"][1] == (4.0, 8.5, "handshake")
    (tmp_path / "bad.json").write_text('{"format": "x"}')
    with pytest.raises(LabelingError, match="field format"):
        GroundTruth.load(tmp_path / "bad.json")
