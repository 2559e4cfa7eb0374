"""Calibration: the temperature fit recovers a known temperature, ECE on constructed data, the
reliability diagram, the sg.recognition.calibrate CLI rewriting a checkpoint's metadata only."""

import json

import numpy as np
import pytest
import torch

from sg.recognition.calibration import (calibrate_logits, expected_calibration_error, fit_temperature, nll, reliability,
                            reliability_diagram, softmax)



def _synthetic(true_t: float, n: int = 4000, k: int = 6, seed: int = 0):
    """Logits whose labels are drawn from softmax(logits / true_t): the calibrated temperature is true_t."""
    rng = np.random.default_rng(seed)
    logits = rng.normal(0, 4.0, (n, k))
    logits[np.arange(n), rng.integers(k, size=n)] += 6.0
    p = softmax(logits, true_t)
    labels = np.array([rng.choice(k, p=row) for row in p])
    return logits, labels


@pytest.mark.parametrize("true_t", [0.5, 2.5])
def test_fit_recovers_a_known_temperature(true_t):
    logits, labels = _synthetic(true_t)
    t = fit_temperature(logits, labels)
    assert abs(t - true_t) / true_t < 0.1, t
    # the fit is the NLL minimum: nearby temperatures are worse
    assert nll(logits, labels, t) <= min(nll(logits, labels, t * 1.2), nll(logits, labels, t / 1.2))
    report = calibrate_logits(logits, labels)
    assert report["ece_after"] < report["ece_before"]
    assert report["accuracy"] == float((logits.argmax(1) == labels).mean())   # argmax unchanged by T


def test_ece_on_constructed_data():
    # 10 windows at confidence 0.9 (bin 13: (13/15, 14/15]), 6 right -> |0.6 - 0.9| = 0.3;
    # 10 windows at confidence 0.5 (bin 7), 5 right -> 0; ECE = 0.5 * 0.3 + 0.5 * 0 = 0.15
    hi = np.tile([0.9, 0.1], (10, 1))
    mid = np.tile([0.5, 0.5], (10, 1))
    probs = np.concatenate([hi, mid])
    labels = np.array([0] * 6 + [1] * 4 + [0] * 5 + [1] * 5)
    assert expected_calibration_error(probs, labels) == pytest.approx(0.15)
    r = reliability(probs, labels)
    assert r.count[13] == 10 and r.count[7] == 10 and r.count.sum() == 20
    assert r.accuracy[13] == pytest.approx(0.6) and r.confidence[13] == pytest.approx(0.9)
    assert np.isnan(r.accuracy[0])
    # perfectly calibrated: confidence 1 and always right
    assert expected_calibration_error(np.tile([1.0, 0.0], (5, 1)), np.zeros(5, int)) == 0.0
    # bin edges: confidence 1.0 is in the last bin; 8/15 exactly in bin 7, just above it in bin 8
    edge = reliability(np.array([[0.0, 1.0], [8 / 15, 7 / 15], [8 / 15 + 1e-6, 7 / 15 - 1e-6]]), np.array([1, 0, 0]))
    assert edge.count[14] == 1 and edge.count[7] == 1 and edge.count[8] == 1


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError):
        fit_temperature(np.zeros((3, 2)), np.zeros(2, int))
    with pytest.raises(ValueError, match="NaN"):
        fit_temperature(np.array([[np.nan, 0.0]]), np.zeros(1, int))


def test_reliability_diagram_is_a_deterministic_png(tmp_path):
    logits, labels = _synthetic(2.0, n=500)
    curves = [("T = 1", softmax(logits)), ("T = 2", softmax(logits, 2.0))]
    reliability_diagram(tmp_path / "a.png", labels, curves)
    reliability_diagram(tmp_path / "b.png", labels, curves)
    a, b = (tmp_path / "a.png").read_bytes(), (tmp_path / "b.png").read_bytes()
    assert a[:8] == b"\x89PNG\r\n\x1a\n" and a == b and len(a) < 100_000


def test_calibrate_cli_rewrites_metadata_not_weights(tmp_path, capsys):
    from sg.recognition.bench import synthetic_dataset
    from sg.recognition.calibrate import main
    from sg.recognition.checkpoint import load_checkpoint, read_metadata, save_checkpoint
    from sg.recognition.model import DualStreamGCN, ModelConfig
    from sg.recognition.recognizer import Recognizer

    ds = synthetic_dataset(num_classes=3, subjects=2, clips_per_class=2, frames=32, seed=3)
    ds.save(tmp_path / "w.npz")
    torch.manual_seed(0)
    model = DualStreamGCN(ModelConfig.small(), 3)
    for h in model.heads():
        torch.nn.init.normal_(h.weight, std=3.0)      # an over-confident model
    ckpt = tmp_path / "m.safetensors"
    digest = save_checkpoint(ckpt, model, {"classes": list(ds.classes), "layout": "hri53",
                                           "model_config": model.config.to_dict()})
    subject = sorted(set(ds.subject.tolist()))[0]
    out = tmp_path / "cal.safetensors"
    assert main(["--checkpoint", str(ckpt), "--data", str(tmp_path / "w.npz"), "--subjects", subject,
                 "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    meta = read_metadata(out)
    assert meta["weights_sha256"] == digest and meta["temperature"] == printed["temperature"]
    assert meta["calibration"]["val_subjects"] == [subject]
    assert meta["calibration"]["windows"] == int((ds.subject == subject).sum())
    assert meta["calibration"]["ece_after"] <= meta["calibration"]["ece_before"] + 1e-9
    assert (tmp_path / "cal.reliability.png").is_file()
    load_checkpoint(out)
    assert Recognizer.from_checkpoint(out).temperature == pytest.approx(meta["temperature"])
    assert main(["--checkpoint", str(ckpt), "--data", str(tmp_path / "w.npz"), "--subjects", "nobody"]) == 2
    assert "nobody" in capsys.readouterr().err


def test_crossfit_ece_is_out_of_sample():
    from sg.recognition.calibration import crossfit_ece

    logits, labels = _synthetic(2.0, n=2000)
    groups = np.where(np.arange(2000) % 2 == 0, "a", "b")
    cf = crossfit_ece(logits, labels, groups)
    assert set(cf["temperature_fitted_without"]) == {"a", "b"}
    t_b = fit_temperature(logits[groups == "a"], labels[groups == "a"])
    assert cf["temperature_fitted_without"]["b"] == pytest.approx(t_b)
    assert cf["ece"] < expected_calibration_error(softmax(logits), labels)
    assert crossfit_ece(logits, labels, np.full(2000, "a")) is None
    assert calibrate_logits(logits, labels, groups=groups)["crossfit"]["ece"] == pytest.approx(cf["ece"])
