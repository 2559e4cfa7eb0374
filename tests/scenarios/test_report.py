"""Table 5 layout, run folder files (figures included) and atomic CSV rewrites."""

import csv
import json
from datetime import datetime, timezone

import cv2
import numpy as np
import pytest

from scenarios.metrics import WindowScore, score_trial, summarize
from scenarios.report import PAPER_TABLE5, RunFolder, format_table5
from sg.core.types import ALL_CLASSES, Behavior


def record(i, gesture, recognized, action):
    probs = np.full(len(ALL_CLASSES), 0.01, np.float32)
    probs[ALL_CLASSES.index(recognized)] = 0.91
    return score_trial(trial=i, participant="live-1", gesture=gesture, take=0, distance_m=2.3, facing=0.0,
                       stroke=(1.0, 2.0), windows=[WindowScore(1.2, 1.7, probs, ALL_CLASSES)],
                       actions=[(1.8, action)] if action else [], first_action_completed=True, min_distance_m=1.05,
                       contacts=0, dropped_frames=0, duration_s=4.0, sensing="rendered")


def test_table5_shows_ours_beside_the_paper():
    records = [record(0, "come", "come", Behavior.APPROACH), record(1, "thumbs_up", "wave", None)]
    text = format_table5(summarize(records))
    come = next(line for line in text.splitlines() if line.startswith("come"))
    assert "1/1" in come and "15/15" in come and "13/15" in come
    thumbs = next(line for line in text.splitlines() if line.startswith("thumbs up"))
    assert "0/1" in thumbs and "14/15" in thumbs and "6/15" in thumbs
    overall = next(line for line in text.splitlines() if line.startswith("Overall"))
    assert "1/2" in overall and "146/150" in overall and "79.3%" in overall and "50.0% (1/2)" in overall
    assert "stop -> approach" in text
    md = format_table5(summarize(records), markdown=True)
    assert md.startswith("| Gesture |") and "| come | Approach | 1/1 | 15/15 | 1/1 | 13/15 |" in md


def test_paper_reference_matches_paper_totals():
    assert sum(v[1] for v in PAPER_TABLE5.values()) == 146
    assert sum(v[3] for v in PAPER_TABLE5.values()) == 150
    assert round(100 * sum(v[2] for v in PAPER_TABLE5.values()) / 150, 1) == 79.3


def test_run_folder_writes_all_files(tmp_path):
    now = datetime(2026, 12, 12, 1, 2, 3, tzinfo=timezone.utc)
    run = RunFolder(tmp_path, "greeter", now=now)
    assert run.path.name == "greeter-20261212-010203"
    assert RunFolder(tmp_path, "greeter", now=now).path.name == "greeter-20261212-010203-1"
    records = [record(1, "wave", "wave", Behavior.WAVE_BACK), record(0, "stop", "stop", Behavior.HALT)]
    run.write_config({"seed": 3})
    run.write_trials(records[:1])   # a crash here would leave one finished trial on disk
    with open(run.trials_path) as f:
        assert [r["gesture"] for r in csv.DictReader(f)] == ["wave"]
    summary = run.finish(records, {"seed": 3, "sensing": "rendered"})
    with open(run.trials_path) as f:
        rows = list(csv.DictReader(f))
    assert [r["trial"] for r in rows] == ["0", "1"]
    assert rows[0]["first_action"] == "halt" and rows[0]["success"] == "True"
    data = json.loads(run.summary_path.read_text())
    assert data["config"]["seed"] == 3 and data["groups"]["overall"]["success"] == 2 == summary["groups"]["overall"]["success"]
    report = run.report_path.read_text()
    assert "| stop | Halt | 1/1 | 15/15 | 1/1 | 14/15 |" in report
    assert not [p for p in run.path.iterdir() if p.name.startswith(".")]   # no temp files left
    for name in FIGURES:   # the figures lie in the run folder, embedded by relative links
        assert (run.path / name).read_bytes()[:4] == b"\x89PNG" and f"]({name})" in report
        assert cv2.imread(str(run.path / name)) is not None


FIGURES = ("confusion_recognition.png", "confusion_behaviour.png", "success_vs_paper.png", "time_to_action.png",
           "closest_approach.png")


def test_same_trials_give_the_same_figures_and_a_broken_figure_keeps_the_report(tmp_path, monkeypatch):
    import scenarios.report as report

    records = [record(1, "wave", "wave", Behavior.WAVE_BACK), record(0, "stop", "come", None)]
    a, b = RunFolder(tmp_path / "a", "greeter"), RunFolder(tmp_path / "b", "greeter")
    a.finish(records, {"seed": 3})
    b.finish(records, {"seed": 3})
    for name in FIGURES:
        assert (a.path / name).read_bytes() == (b.path / name).read_bytes()

    def broken(*args, **kwargs):
        raise ValueError("no figure today")

    monkeypatch.setattr(report, "histogram", broken)
    c = RunFolder(tmp_path / "c", "greeter")
    with pytest.warns(RuntimeWarning, match="figures not drawn"):
        c.finish(records, {"seed": 3})
    text = c.report_path.read_text()
    assert "| wave | Wave back | 1/1 |" in text and "no figure today" in text and "](" not in text


def test_every_report_carries_the_measured_fidelity_gap_and_says_when_it_does_not_apply(tmp_path):
    from scenarios.report import FIDELITY_PATH, fidelity_line

    doc = json.loads(FIDELITY_PATH.read_text())
    score = doc["behaviour_success"]
    gap = 100 * (score[doc["default"]] - score[doc["reference"]])
    mine = {"model_version": doc["model_version"], "sensing": "rendered", "world": {"noise_model": "fitted"}}
    line = fidelity_line(mine)
    assert f"{gap:+.1f} points" in line and doc["model_version"] in line and "not measured" not in line
    assert "not measured" in fidelity_line(dict(mine, model_version="0123456789ab"))
    assert "sensing is pixels" in fidelity_line(dict(mine, sensing="pixels"))
    assert "modelled one" in fidelity_line(dict(mine, world={"noise_model": "modelled"}))
    broken = tmp_path / "fidelity.json"
    broken.write_text(json.dumps({"format": "sg-fidelity/1", "behaviour_success": {}}))
    assert "unknown" in fidelity_line(mine, broken) and "fidelity.json" in fidelity_line(mine, broken)
