"""The harness's figures: each writes a PNG that opens, identical bytes for identical inputs; the
greeter figures from trial records; the tuner's front.png written and embedded."""

import math

import cv2
import numpy as np

from scenarios.metrics import WindowScore, score_trial, summarize
from scenarios.plots import (
    confusion_matrix,
    histogram,
    latency_histograms,
    markdown_figures,
    per_class_before_after,
    success_vs_paper,
    tuning_front,
)
from scenarios.report import NO_ACTION, NO_WINDOW, greeter_figures
from sg.core.types import ALL_CLASSES, NEW_CLASSES, Behavior


def _opens(path):
    assert path.stat().st_size > 1000 and path.read_bytes()[:4] == b"\x89PNG"
    image = cv2.imread(str(path))
    assert image is not None and image.shape[0] >= 150 and image.shape[1] >= 200 and np.ptp(image) > 0
    return image


def _same_bytes(tmp_path, draw):
    """``draw(path)`` twice gives the same bytes, and a PNG that opens; returns the bytes."""
    draw(tmp_path / "a.png")
    draw(tmp_path / "b.png")
    _opens(tmp_path / "a.png")
    data = (tmp_path / "a.png").read_bytes()
    assert data == (tmp_path / "b.png").read_bytes()
    assert not list(tmp_path.glob(".*"))   # atomic writes leave no temporary files
    return data


def test_confusion_matrix(tmp_path):
    counts = np.array([[3, 0, 1], [0, 2, 0]])
    _same_bytes(tmp_path, lambda p: confusion_matrix(p, counts, ["stop", "wave"], ["stop", "wave", "none"],
                                                     xlabel="recognized", expected=[0, 1]))
    confusion_matrix(tmp_path / "c.png", np.zeros((1, 1)), ["stop"], ["none"], xlabel="x", expected=[None])
    _opens(tmp_path / "c.png")


def test_success_vs_paper(tmp_path):
    _same_bytes(tmp_path, lambda p: success_vs_paper(p, {"stop": (1, 1), "wave": (0, 1), "mine": (1, 2)},
                                                     {"stop": (14, 15), "wave": (14, 15)}))


def test_histogram(tmp_path):
    groups = {"success": [0.4, 0.7, 0.9, -0.2], "failure": [1.5, math.nan]}
    _same_bytes(tmp_path, lambda p: histogram(p, groups, xlabel="s", marks=[(0.0, "onset")]))
    histogram(tmp_path / "one.png", {"x": [1.2]}, xlabel="m", marks=[(1.0, "social distance")])
    histogram(tmp_path / "none.png", {"x": [], "y": [math.nan]}, xlabel="m")
    _opens(tmp_path / "one.png")
    _opens(tmp_path / "none.png")


def test_latency_histograms(tmp_path):
    rng = np.random.default_rng(0)
    modules = ("render", "detection", "pose", "total")
    times = {n: {m: rng.gamma(2.0, 0.002 * n * (k + 1), 100) for k, m in enumerate(modules)} for n in (1, 3)}
    times[3]["pose"][:] = np.nan   # a module that timed nothing
    _same_bytes(tmp_path, lambda p: latency_histograms(p, times, modules, {"render": "Render"}, title="t"))


def test_per_class_before_after(tmp_path):
    before = {c: (0.0 if c in NEW_CLASSES else 0.9) for c in ALL_CLASSES}
    after = {c: 0.8 for c in ALL_CLASSES}
    _same_bytes(tmp_path, lambda p: per_class_before_after(p, ALL_CLASSES, before, after, new=NEW_CLASSES))
    per_class_before_after(tmp_path / "base.png", ALL_CLASSES[:3], before, None)
    _opens(tmp_path / "base.png")


def test_tuning_front(tmp_path):
    rng = np.random.default_rng(1)
    success, violations = rng.uniform(0.4, 0.95, 40), rng.integers(0, 4, 40)
    _same_bytes(tmp_path, lambda p: tuning_front(p, success, violations, [2, 5, 9], best=5, paper=0))
    tuning_front(tmp_path / "empty.png", [], [], [], best=None, paper=None)
    _opens(tmp_path / "empty.png")


def test_markdown_figures_embed_relative_links():
    md = markdown_figures([("a.png", "First"), ("b_second.png", "Second")])
    assert md.startswith("## Figures") and "![a](a.png)" in md and "![b second](b_second.png)" in md
    assert "*First*" in md and "*Second*" in md
    assert markdown_figures([]) == ""


def _record(i, gesture, recognized, action, *, facing=0.0, min_distance=1.2, t_action=1.8):
    probs = np.full(len(ALL_CLASSES), 0.01, np.float32)
    windows = []
    if recognized:
        probs[ALL_CLASSES.index(recognized)] = 0.91
        windows = [WindowScore(1.2, 1.7, probs, ALL_CLASSES)]
    return score_trial(trial=i, participant="live-1", gesture=gesture, take=0, distance_m=2.3, facing=facing,
                       stroke=(1.0, 2.0), windows=windows, actions=[(t_action, action)] if action else [],
                       first_action_completed=True, min_distance_m=min_distance, contacts=0, dropped_frames=0,
                       duration_s=4.0, sensing="rendered")


def _records():
    return [_record(0, "stop", "stop", Behavior.HALT, min_distance=2.2),
            _record(1, "wave", "wave", Behavior.WAVE_BACK, min_distance=2.3),
            _record(2, "come", "come", Behavior.APPROACH, min_distance=1.12),
            _record(3, "thumbs_up", "salute", Behavior.SALUTE, min_distance=1.15),
            _record(4, "stop", "", None, min_distance=2.4),                            # no window, no action
            _record(5, "idle", "idle", None, facing=math.pi, min_distance=2.2),       # not facing: no action is right
            _record(6, "wave", "wave", Behavior.WAVE_BACK, t_action=0.5)]              # in the lead-in


def test_greeter_figures_from_trial_records(tmp_path, monkeypatch):
    import scenarios.report as report

    drawn = {}
    real = report.confusion_matrix

    def spy(path, counts, rows, cols, **kw):
        drawn[path.name] = (np.asarray(counts), list(rows), list(cols), kw.get("expected"))
        return real(path, counts, rows, cols, **kw)

    monkeypatch.setattr(report, "confusion_matrix", spy)
    records = _records()
    figures = greeter_figures(tmp_path, records, summarize(records))
    names = [name for name, _ in figures]
    assert names == ["confusion_recognition.png", "confusion_behaviour.png", "success_vs_paper.png",
                     "time_to_action.png", "closest_approach.png"]
    for name in names:
        _opens(tmp_path / name)
    counts, rows, cols, expected = drawn["confusion_recognition.png"]
    assert rows == ["come", "wave", "stop", "idle", "thumbs_up"]
    assert cols == ["come", "wave", "stop", "idle", "salute", "thumbs_up", NO_WINDOW]
    assert counts[rows.index("stop"), cols.index("stop")] == 1 and counts[rows.index("stop"), cols.index(NO_WINDOW)] == 1
    assert counts[rows.index("thumbs_up"), cols.index("salute")] == 1 and counts.sum() == len(records)
    assert [cols[j] for j in expected] == rows
    counts, rows, cols, expected = drawn["confusion_behaviour.png"]
    assert cols == ["approach", "wave_back", "halt", "salute", "acknowledge", NO_ACTION]
    assert counts[rows.index("wave"), cols.index("wave_back")] == 2
    assert counts[rows.index("stop"), cols.index(NO_ACTION)] == 1
    assert counts[rows.index("idle"), cols.index(NO_ACTION)] == 1
    assert [cols[j] for j in expected] == ["approach", "wave_back", "halt", "approach", "acknowledge"]
    # Deterministic: the same records give the same bytes.
    again = tmp_path / "again"
    greeter_figures(again, records, summarize(records))
    for name in names:
        assert (again / name).read_bytes() == (tmp_path / name).read_bytes()


def test_tune_writes_and_embeds_its_front(pools, tmp_path, capsys):
    from scenarios.tune import FRONT_PNG, main

    run_dir = tmp_path / "run"
    assert main(["--traces", str(pools["lab"]), str(pools["adapt"]), "--out", str(tmp_path / "tuned.json"),
                 "--run-dir", str(run_dir), "--budget", "6", "--quiet"]) == 0
    capsys.readouterr()
    _opens(run_dir / FRONT_PNG)
    assert f"]({FRONT_PNG})" in (run_dir / "report.md").read_text()
