"""scenarios.adaptation: ground-truth timelines of deployment trials and the Table 4 layout."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from scenarios.adaptation import PAPER_TABLE4, format_table4, ground_truth_of


def test_ground_truth_has_idle_around_the_gesture():
    rec = SimpleNamespace(duration=6.0, meta={"segments": {"onset": [1.1, 1.5], "stroke": [1.5, 3.0], "hold": [3.0, 3.5],
                                                            "retraction": [3.5, 4.2]}})
    gt = ground_truth_of([SimpleNamespace(index=3, recording=rec, gesture="salute")])
    assert gt.timelines["trial-0003"] == [(0.0, 1.1, "idle"), (1.1, 4.2, "salute"), (4.2, 6.0, "idle")]


def test_table4_layout_has_ours_and_the_paper_side_by_side():
    m = lambda a, f, o, n: {"clips": 40, "accuracy": a, "macro_f1": f, "original_accuracy": o, "new_accuracy": n}  # noqa: E731
    results = {
        "test": {"base": m(0.7, 0.6, 1.0, 0.0), "fine_tuned": m(0.9, 0.85, 0.95, float(np.float64(0.8)))},
        "counts": {"trials": 100, "segments": 30, "clips_proposed": 90, "clips_kept": 25, "labels_rejected": 2,
                   "pseudo_clips": 23, "pseudo_windows": 180},
        "config": {"min_clip_s": 3.0},
        "gate": {"passed": True, "reasons": []},
    }
    text = format_table4(results)
    assert "| Overall 10-class clip accuracy | 70.0 | 90.0 | +20.0 | 64.6 | 87.9 | +23.3 |" in text
    assert "| New 3-class clip accuracy | - | 80.0 | - | - | 67.6 | - |" in text
    assert "| Original 7-class clip accuracy | 100.0 | 95.0 | -5.0 | 98.5 | 98.5 | +0.0 |" in text
    assert "90 single-action clips proposed, 25 kept" in text and "(paper: 271 -> 71)" in text
    assert PAPER_TABLE4["macro_f1"] == (56.7, 88.5)
