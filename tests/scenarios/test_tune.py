"""python -m scenarios.tune: search on fast mode, the front, the saved parameter file."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from scenarios.env.traces import synthetic_traces
from scenarios.tune import (
    Candidate,
    Evaluator,
    TuneConfig,
    TuneError,
    best_safe,
    main,
    pareto_front,
    search,
)
from sg.control.conservative import ConservativeParams
from sg.core.types import ALL_CLASSES


def _candidate(index, success, violations, precision):
    return Candidate(index, ConservativeParams(), (0.6, 0.4), 0.0, success, precision, violations, {})


def test_front_keeps_only_undominated_candidates():
    a = _candidate(0, 0.5, 0, 0.9)
    b = _candidate(1, 0.7, 0, 0.95)   # dominates a
    c = _candidate(2, 0.9, 2, 0.80)   # more success, but unsafe: stays on the front
    d = _candidate(3, 0.6, 3, 0.70)   # dominated by b
    front = pareto_front([a, b, c, d])
    assert [x.index for x in front] == [1, 2]
    assert best_safe([a, b, c, d]) is b
    assert best_safe([c, d]) is None


def test_search_is_deterministic_and_never_prefers_an_unsafe_candidate(pools):
    evaluator = Evaluator(pools)
    try:
        config = TuneConfig(budget=12, seed=4)
        first = search(evaluator, config, progress=False)
        second = search(evaluator, config, progress=False)
    finally:
        evaluator.close()
    assert [c.row() for c in first] == [c.row() for c in second]
    paper = first[0]
    assert paper.params == ConservativeParams() and paper.face == (0.6, 0.4)
    best = best_safe(first)
    assert best.violations == 0
    assert all(not (c.violations == 0 and c.success > best.success) for c in first)
    assert best.success >= paper.success and best.success > 0


def test_cli_saves_a_policy_file_scenarios_greeter_can_load(pools, tmp_path, capsys):
    out = tmp_path / "tuned.json"
    run_dir = tmp_path / "run"
    rc = main(["--traces", str(pools["lab"]), str(pools["adapt"]), "--out", str(out), "--run-dir", str(run_dir),
               "--budget", "16", "--quiet"])
    assert rc == 0
    params = ConservativeParams.load(out)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["best"]["params"] == params.to_dict()
    assert summary["best"]["violations"] == 0
    for name in ("candidates.csv", "front.csv", "report.md"):
        assert (run_dir / name).stat().st_size > 0
    assert len((run_dir / "candidates.csv").read_text().strip().splitlines()) == 1 + 16
    assert "Behaviour-success / safety front" in capsys.readouterr().out


def _stop_looks_like_come(path):
    """Traces in which every stop trial is recognized, confidently, as come (an unsafe recognizer)."""
    from scenarios.env.traces import TraceSet

    traces = synthetic_traces(ALL_CLASSES, participants=1, seed=5, pool="lab", confidence=(0.95, 0.98))
    frames = {k: v.copy() for k, v in traces.frames.items()}
    stop, come = ALL_CLASSES.index("stop"), ALL_CLASSES.index("come")
    rows = np.isin(frames["trial"], np.flatnonzero(traces.trials["gesture"] == "stop"))
    for name in ("fused", "body", "hand"):
        frames[name][rows, stop], frames[name][rows, come] = frames[name][rows, come], frames[name][rows, stop].copy()
    confident = frames["confident"][rows]   # perception's confident label too
    frames["confident"][rows] = np.where(confident == stop, come, np.where(confident == come, stop, confident))
    TraceSet(traces.classes, traces.fps, traces.pool, frames, traces.trials, traces.image_size, traces.meta).save(path)


def test_cli_saves_nothing_when_no_candidate_is_safe(tmp_path, capsys):
    out = tmp_path / "tuned.json"
    _stop_looks_like_come(tmp_path / "lab.npz")
    # Budget 1 evaluates only the paper's parameters, which approach when stop looks like come.
    assert main(["--traces", str(tmp_path / "lab.npz"), "--out", str(out), "--run-dir", str(tmp_path / "run"),
                 "--budget", "1", "--quiet"]) == 1
    assert not out.exists() and "nothing saved" in capsys.readouterr().err


def test_cli_refuses_missing_traces_and_the_live_pool(tmp_path, capsys):
    assert main(["--traces", str(tmp_path / "nope.npz"), "--quiet"]) == 2
    assert "nope.npz: no such file" in capsys.readouterr().err
    live = tmp_path / "live.npz"
    synthetic_traces(ALL_CLASSES, gestures=("wave",), participants=1, pool="live").save(live)
    assert main(["--traces", str(live), "--quiet", "--out", str(tmp_path / "p.json")]) == 2
    assert "live pool" in capsys.readouterr().err
    with pytest.raises(TuneError, match="--budget"):
        TuneConfig(budget=0)


def test_acted_precision_is_nan_only_when_nothing_acted(pools):
    evaluator = Evaluator({"lab": pools["lab"]})
    try:
        never = evaluator.evaluate(1, ConservativeParams(threshold=1.0), (0.6, 0.4))
    finally:
        evaluator.close()
    assert math.isnan(never.acted_precision) and never.success == 0.0 and never.violations == 0
