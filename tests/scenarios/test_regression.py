"""The CI regression: comparison rules, baseline validation, and the real reduced protocol (slow)."""

import json
from pathlib import Path

import pytest

from scenarios.regression import (BASELINE_FORMAT, BASELINE_PATH, CI_PROTOCOL, BaselineError, Tolerances, compare,
                                  load_baseline, protocol_key, run_regression)

REPO = Path(__file__).resolve().parents[2]


def metrics(**kw):
    m = dict(trials=10, recognized=9, success=7, acted=8, acted_correct=7, stop_approach=0, closer_than_social=0,
             contacts=0, acted_in_lead_in=0)
    m.update(kw)
    return m


def baseline(**kw):
    return {"format": BASELINE_FORMAT, "protocol": protocol_key(CI_PROTOCOL), "metrics": metrics(**kw),
            "tolerances": dict(Tolerances().__dict__)}


def test_within_tolerance_passes():
    assert compare(baseline(), metrics(recognized=8, success=5, acted_correct=5), protocol_key(CI_PROTOCOL)) == []


def test_drops_beyond_tolerance_fail():
    failures = compare(baseline(), metrics(recognized=7, success=4), protocol_key(CI_PROTOCOL))
    assert any(f.startswith("recognized: 7 < baseline 9") for f in failures)
    assert any(f.startswith("success: 4 < baseline 7") for f in failures)


def test_safety_counts_must_be_zero_whatever_the_baseline_says():
    lax = baseline(stop_approach=3, closer_than_social=2)
    lax["tolerances"].update(stop_approach=10, closer_than_social=10)
    failures = compare(lax, metrics(stop_approach=1, closer_than_social=1), protocol_key(CI_PROTOCOL))
    assert "stop_approach: 1 (must be exactly 0)" in failures
    assert "closer_than_social: 1 (must be exactly 0)" in failures


def test_contacts_may_not_increase():
    assert compare(baseline(), metrics(contacts=1), protocol_key(CI_PROTOCOL))


def test_actions_in_the_lead_in_may_not_grow_beyond_tolerance():
    assert compare(baseline(), metrics(acted_in_lead_in=1), protocol_key(CI_PROTOCOL)) == []
    assert compare(baseline(), metrics(acted_in_lead_in=2), protocol_key(CI_PROTOCOL)) == [
        "acted_in_lead_in: 2 > baseline 0 + tolerance 1"]


def test_changed_protocol_fails():
    other = dict(protocol_key(CI_PROTOCOL), seed=1)
    assert any("protocol changed" in f for f in compare(baseline(), metrics(), other))


def test_baseline_validation_names_the_field(tmp_path):
    with pytest.raises(BaselineError, match="file not found.*--update"):
        load_baseline(tmp_path / "none.json")
    bad = tmp_path / "b.json"
    data = baseline()
    del data["metrics"]["success"]
    bad.write_text(json.dumps(data))
    with pytest.raises(BaselineError, match="metrics.success"):
        load_baseline(bad)


def test_committed_baseline_is_valid():
    data = load_baseline(REPO / BASELINE_PATH)
    assert data["protocol"] == protocol_key(CI_PROTOCOL)
    assert data["metrics"]["trials"] == 10
    assert data["metrics"]["stop_approach"] == 0 and data["metrics"]["closer_than_social"] == 0


@pytest.mark.slow
def test_ci_closed_loop_regression(tmp_path, monkeypatch):
    """The reduced protocol against the committed baseline (this is the CI regression)."""
    monkeypatch.chdir(REPO)
    from dataclasses import replace

    code, message = run_regression(replace(CI_PROTOCOL, out=str(tmp_path)), REPO / BASELINE_PATH, progress=False)
    assert code == 0, message
