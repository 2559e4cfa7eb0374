"""Verification: terminal review (key-frame strip + accept/reject/relabel) and the automatic reviewer."""

from __future__ import annotations

import io

import cv2
import numpy as np
import pytest

from sg.adaptation.labeling.oracle import GroundTruth
from sg.adaptation.labeling.review import AutoReviewer, TerminalReviewer, keyframe_strip
from sg.adaptation.segments.store import SegmentStore
from sg.core.types import LabeledClip, Segment


def store_with_clips(tmp_path, labels: list[tuple[float, float, str]]) -> SegmentStore:
    store = SegmentStore(tmp_path / "st")
    n = 201
    z = np.zeros
    seg = Segment("s1_a", 1, 0.0, 20.0, z((n, 11, 3), np.float32), z((n, 42, 3), np.float32), z((n, 3), np.float32),
                  np.linspace(0.0, 20.0, n), "v", ("idle",), 0.5, (0.5, 0.1, 0.1), meta={"session": "s1"})
    frames = [np.full((24, 32, 3), 10 * i, np.uint8) for i in range(21)]
    store.add(seg, frames, [float(i) for i in range(21)], 1.0)
    store.set_labels("s1_a", [LabeledClip("s1_a", a, b, lab, "test") for a, b, lab in labels])
    return store


GT = GroundTruth({"s1": [(0.0, 5.0, "handshake"), (5.0, 10.0, "salute"), (10.0, 20.0, "thumbs_up")]})


def test_keyframe_strip_tiles_n_frames():
    frames = np.zeros((30, 48, 64, 3), np.uint8)
    strip = keyframe_strip(frames, np.arange(30) / 10, n=5, height=60)
    assert strip.shape == (60, 5 * 80, 3) and strip.dtype == np.uint8
    with pytest.raises(ValueError, match="no frames"):
        keyframe_strip(frames[:0], np.zeros(0))


def test_terminal_review_accept_reject_relabel_and_retry(tmp_path):
    store = store_with_clips(tmp_path, [(0.0, 4.5, "handshake"), (5.0, 9.5, "wave"), (10.0, 19.0, "salute"), (19.0, 20.0, "idle")])
    answers = iter(["a", "x", "r", "l thumbz", "l thumbs up"])
    out = io.StringIO()
    summary = TerminalReviewer(store, reviewer="ana", input_fn=lambda prompt: next(answers), out=out).review()
    assert (summary.accepted, summary.rejected, summary.relabelled, summary.skipped) == (1, 1, 1, 0)
    text = out.getvalue()
    assert "proposed label: wave" in text and "unknown class 'thumbz'" in text and "answer a, r" in text
    labs = store.labels(kept=True)
    assert [(lab.decision, lab.verified_label, lab.reviewer) for lab in labs] == [
        ("accept", "handshake", "ana"), ("reject", None, "ana"), ("relabel", "thumbs_up", "ana")]
    strip = store.keyframes_dir / f"s1_a-{labs[0].label_id}.png"
    img = cv2.imread(str(strip))
    assert img is not None and img.shape[0] == 160 and str(strip) in text
    assert store.labels(kept=False)[0].decision is None  # the 1 s clip is never shown


def test_terminal_review_quit_leaves_the_rest_pending(tmp_path):
    store = store_with_clips(tmp_path, [(0.0, 4.5, "handshake"), (5.0, 9.5, "salute")])
    answers = iter(["s", "q"])
    summary = TerminalReviewer(store, input_fn=lambda p: next(answers), out=io.StringIO()).review()
    assert summary.skipped == 1 and len(store.labels(pending=True)) == 2


def test_auto_reviewer_rejects_disagreeing_labels_at_its_accuracy(tmp_path):
    labels = [(0.0, 4.5, "handshake"), (5.0, 9.5, "wave"), (10.0, 19.0, "thumbs_up")]
    perfect = store_with_clips(tmp_path / "a", labels)
    s = AutoReviewer(perfect, GT, accuracy=1.0).review()
    assert (s.accepted, s.rejected) == (2, 1)
    assert [lab.verified_label for lab in perfect.labels()] == ["handshake", None, "thumbs_up"]
    assert perfect.labels()[1].note == "ground truth salute"
    contrary = store_with_clips(tmp_path / "b", labels)
    AutoReviewer(contrary, GT, accuracy=0.0).review()
    assert [lab.decision for lab in contrary.labels()] == ["reject", "accept", "reject"]
    with pytest.raises(ValueError, match="accuracy"):
        AutoReviewer(contrary, GT, accuracy=1.5)


def test_auto_reviewer_accuracy_is_statistical(tmp_path):
    labels = [(0.05 * i, 0.05 * i + 3.5, "handshake") for i in range(20)]  # all within [0, 5]: all correct
    store = store_with_clips(tmp_path, labels)
    s = AutoReviewer(store, GT, accuracy=0.7, seed=1).review()
    assert s.accepted + s.rejected == 20 and 8 <= s.accepted <= 19
