"""scenarios.fidelity: the record of behaviour success per sensing mode, from run folders that belong together."""

from __future__ import annotations

import json

import pytest

from scenarios.fidelity import FidelityError, fidelity_record, main
from scenarios.report import fidelity_line


def _run(root, name, sensing, noise, success, version="0f2c6ce56c82", n=150):
    folder = root / name
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"sensing": sensing, "world": {"noise_model": noise},
                                                    "model_version": version, "machine": "test"}))
    (folder / "summary.json").write_text(json.dumps({"groups": {"overall": {"n": n, "success_rate": success}}}))
    return folder


def test_the_record_holds_each_mode_and_the_report_quotes_its_gap(tmp_path):
    fitted = _run(tmp_path, "a", "rendered", "fitted", 0.9)
    pixels = _run(tmp_path, "b", "pixels", "fitted", 0.85)
    out = tmp_path / "fidelity.json"
    assert main(["--rendered-fitted", str(fitted), "--pixels", str(pixels), "--out", str(out)]) == 0
    record = json.loads(out.read_text())
    assert record["behaviour_success"] == {"rendered-fitted": 0.9, "pixels": 0.85} and record["trials"] == 150
    assert "+5.0 points" in fidelity_line({"model_version": "0f2c6ce56c82", "sensing": "rendered"}, out)


def test_runs_that_do_not_belong_together_are_refused_naming_the_folder(tmp_path, capsys):
    fitted = _run(tmp_path, "a", "rendered", "fitted", 0.9)
    modelled = _run(tmp_path, "m", "rendered", "modelled", 0.9)
    other_model = _run(tmp_path, "b", "pixels", "fitted", 0.85, version="ffffffffffff")
    with pytest.raises(FidelityError, match="model"):
        fidelity_record({"rendered-fitted": fitted, "pixels": other_model})
    with pytest.raises(FidelityError, match=r"m/config\.json: field 'world\.noise_model'"):
        fidelity_record({"rendered-fitted": modelled, "pixels": other_model})
    assert main(["--rendered-fitted", str(fitted)]) == 2
    assert "--pixels" in capsys.readouterr().err
