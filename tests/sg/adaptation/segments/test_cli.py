"""python -m sg.adaptation.segments: list, show, export (sg-windows/1 of verified clips), check, label, review --auto."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sg.adaptation.labeling.oracle import GroundTruth
from sg.adaptation.segments.__main__ import main
from sg.adaptation.segments.dataset import verified_windows
from sg.adaptation.segments.store import SegmentStore, SegmentStoreError
from sg.core.types import ALL_CLASSES, LabeledClip, Segment
from sg.recognition.windows import WindowDataset

FPS = 10.0


def build_store(root) -> SegmentStore:
    """Two segments of 8 s at 10 fps whose body x-coordinate is the frame time."""
    store = SegmentStore(root)
    for k, (sid, t0) in enumerate((("s1_a", 0.0), ("s1_b", 20.0))):
        n = 81
        t = t0 + np.arange(n) / FPS
        body = np.zeros((n, 11, 3), np.float32)
        body[..., 0] = t[:, None]
        body[..., 2] = 1.0
        seg = Segment(sid, k + 1, float(t[0]), float(t[-1]), body, np.full((n, 42, 3), 0.5, np.float32),
                      np.zeros((n, 3), np.float32), t, "v1", ("idle", "wave"), 0.4 + k / 10, (0.6, 0.2, 0.1),
                      image_size=(32, 24), meta={"session": "s1"})
        store.add(seg, [np.zeros((24, 32, 3), np.uint8)] * 9, list(t0 + np.arange(9.0)), 1.0)
    return store


def test_list_show_and_json(tmp_path, capsys):
    build_store(tmp_path / "st").close()
    assert main(["list", "--store", str(tmp_path / "st")]) == 0
    out = capsys.readouterr().out
    assert "s1_a" in out and "s1_b" in out and "2 segments, 0 with damaged files" in out
    assert main(["show", "--store", str(tmp_path / "st"), "s1_b", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["u"] == pytest.approx(0.5) and info["track_id"] == 2 and info["status"] == "ok"
    assert main(["show", "--store", str(tmp_path / "st"), "nope"]) == 2
    assert "no segment with segment_id 'nope'" in capsys.readouterr().err
    assert main(["list", "--store", str(tmp_path / "missing")]) == 2


def test_label_review_export_pipeline(tmp_path, capsys):
    store = build_store(tmp_path / "st")
    store.close()
    gt = tmp_path / "gt.json"
    GroundTruth({"s1": [(0.0, 1.5, "idle"), (1.5, 8.0, "salute"), (20.0, 28.0, "handshake")]}).save(gt)
    root = str(tmp_path / "st")
    assert main(["label", "--store", root, "--labeler", "oracle", "--ground-truth", str(gt),
                 "--wrong-label-rate", "0", "--jitter", "0"]) == 0
    assert "labelled 2 segments: 3 clips, 2 of at least 3 s kept" in capsys.readouterr().out
    assert main(["review", "--store", root, "--auto", "--ground-truth", str(gt)]) == 0
    assert "accepted 2, rejected 0" in capsys.readouterr().out
    out = tmp_path / "pseudo.npz"
    assert main(["export", "--store", root, "--out", str(out)]) == 0
    data = WindowDataset.load(out)
    assert data.classes == ALL_CLASSES
    # salute clip 1.5-8.0 s -> frames 15..80 (66 frames) -> 7 windows; handshake 20-28 s -> 81 frames -> 9 windows.
    assert len(data) == 16 and data.window == 16
    assert sorted(set(data.label.tolist())) == [ALL_CLASSES.index("handshake"), ALL_CLASSES.index("salute")]
    first = data.subset(data.label == ALL_CLASSES.index("salute")).body[0, :, 0, 0]
    np.testing.assert_allclose(first, 1.5 + np.arange(16) / FPS, atol=1e-5)
    assert set(data.subject.tolist()) == {"s1/k1", "s1/k2"}
    assert main(["check", "--store", root]) == 0


def test_export_skips_damaged_and_rejected_and_refuses_empty(tmp_path):
    store = build_store(tmp_path / "st")
    for sid, t0 in (("s1_a", 0.0), ("s1_b", 20.0)):
        [lab] = store.set_labels(sid, [LabeledClip(sid, t0 + 0.5, t0 + 7.5, "thumbs_up", "t")])
        store.decide(lab.label_id, "accept")
    store.record("s1_b").clip_path.unlink()
    data, summary = verified_windows(store, ALL_CLASSES)
    assert (summary.clips_used, summary.skipped_unhealthy) == (1, 1) and set(data.clip.tolist()) == {f"s1_a#{1}"}
    with pytest.raises(SegmentStoreError, match="1 outside the vocabulary"):
        verified_windows(store, ALL_CLASSES[:7])  # thumbs_up is not among the original 7
    store.decide(1, "reject")
    with pytest.raises(SegmentStoreError, match="no verified clip"):
        verified_windows(store, ALL_CLASSES)
