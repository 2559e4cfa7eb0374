"""P1 evaluation: column semantics, Table 1 aggregation, LOSO folds (serial and parallel), CLI."""

import json

import numpy as np

import pytest
import torch

from sg.recognition.bench import synthetic_dataset
from sg.recognition.checkpoint import save_checkpoint
from sg.recognition.evaluate import COLUMNS, aggregate_loso, evaluate_model, loso, main, markdown_table
from sg.recognition.model import DualStreamGCN, ModelConfig
from sg.recognition.train import TrainConfig



@pytest.fixture(scope="module")
def small():
    return synthetic_dataset(num_classes=3, subjects=2, clips_per_class=2, frames=32, seed=3)


def test_evaluate_model_columns(small):
    torch.manual_seed(0)
    model = DualStreamGCN(ModelConfig.small(), 3)
    res = evaluate_model(model, small, realizations=3, seed=0)
    assert set(COLUMNS) <= set(res) and res["n"] == len(small)
    assert len(res["clean"]["values"]) == 1 and res["clean"]["std"] == 0
    for col in ("hand", "arm", "temporal_hand", "r10", "r20", "r30", "r40", "r60"):
        assert len(res[col]["values"]) == 3 and all(0 <= v <= 1 for v in res[col]["values"])
    again = evaluate_model(model, small, realizations=3, seed=0)
    assert again["r40"]["values"] == res["r40"]["values"]


def test_aggregate_matches_table_1_definition():
    def fold(subject, n, clean, hand):
        return {"mode": "standard", "subject": subject,
                "counts": {"n": n, "clean": [clean], **{c: list(hand) for c in COLUMNS if c != "clean"}}}
    table = aggregate_loso([fold("a", 10, 9, (5, 6, 7)), fold("b", 30, 15, (15, 15, 15))], ["standard"])
    row = table["standard"]
    assert row["clean"]["mean"] == pytest.approx((0.9 + 0.5) / 2) and row["clean"]["std"] == pytest.approx(0.2)
    assert row["hand"]["values"] == pytest.approx([20 / 40, 21 / 40, 22 / 40])
    md = markdown_table(table)
    assert "| Standard | 70.0 ± 20.0 | 52.5 ± 2.0 |" in md


def test_loso_serial(small, tmp_path):
    cfg = TrainConfig(epochs=1, batch_size=16, model=ModelConfig.small(), precision="fp32")
    report = loso(small, cfg, tmp_path, modes=("standard",), realizations=2, workers=1, threads=1,
                  progress=False)
    row = report["table"]["standard"]
    assert row["folds"] == 2 and row["windows"] == len(small) and len(row["hand"]["values"]) == 2
    assert (tmp_path / "loso.md").read_text().count("| Standard |") == 1
    assert json.loads((tmp_path / "loso.json").read_text())["table"]["standard"]["folds"] == 2
    for s in ("s00", "s01"):
        assert (tmp_path / "folds" / "standard" / s / "model.safetensors").exists()
    with pytest.raises(ValueError, match="s09"):
        loso(small, cfg, tmp_path / "x", subjects=["s09"], workers=1, threads=1, progress=False)


@pytest.mark.slow
def test_loso_parallel_processes_match_serial(small, tmp_path):
    cfg = TrainConfig(epochs=1, batch_size=16, model=ModelConfig.small(), precision="fp32", threads=1)
    serial = loso(small, cfg, tmp_path / "a", modes=("standard", "occlusion_aug"), realizations=1, workers=1,
                  threads=1, progress=False)
    parallel = loso(small, cfg, tmp_path / "b", modes=("standard", "occlusion_aug"), realizations=1, workers=2,
                    threads=1, progress=False)
    for mode in ("standard", "occlusion_aug"):
        assert serial["table"][mode]["clean"] == parallel["table"][mode]["clean"]


def test_cli_scores_a_checkpoint(small, tmp_path, capsys):
    torch.manual_seed(0)
    model = DualStreamGCN(ModelConfig.small(), 3)
    ckpt = tmp_path / "m.safetensors"
    save_checkpoint(ckpt, model, {"classes": list(small.classes), "layout": "hri53", "model_config": model.config.to_dict()})
    small.save(tmp_path / "w.npz")
    assert main(["--data", str(tmp_path / "w.npz"), "--out", str(tmp_path / "ev"), "--checkpoint", str(ckpt),
                 "--realizations", "1"]) == 0
    assert "| Clean |" in capsys.readouterr().out
    assert json.loads((tmp_path / "ev" / "eval.json").read_text())["result"]["n"] == len(small)
    assert main(["--data", str(tmp_path / "w.npz"), "--out", str(tmp_path / "ev2")]) == 2


def test_cli_reports_calibration_with_the_checkpoint_temperature(small, tmp_path, capsys):
    torch.manual_seed(0)
    model = DualStreamGCN(ModelConfig.small(), 3)
    for h in model.heads():
        torch.nn.init.normal_(h.weight, std=3.0)
    small.save(tmp_path / "w.npz")
    reports = {}
    for t in (1.0, 3.0):
        ckpt = tmp_path / f"m{t}.safetensors"
        save_checkpoint(ckpt, model, {"classes": list(small.classes), "layout": "hri53",
                                      "model_config": model.config.to_dict(), "temperature": t})
        out = tmp_path / f"ev{t}"
        assert main(["--data", str(tmp_path / "w.npz"), "--out", str(out), "--checkpoint", str(ckpt),
                     "--realizations", "1"]) == 0
        assert "ECE" in capsys.readouterr().out and "ECE" in (out / "eval.md").read_text()
        assert (out / "reliability.png").read_bytes()[:4] == b"\x89PNG"
        reports[t] = json.loads((out / "eval.json").read_text())["calibration"]
    a, b = reports[1.0], reports[3.0]
    assert a["temperature"] == 1.0 and b["temperature"] == 3.0
    assert a["ece"] == a["ece_uncalibrated"] == b["ece_uncalibrated"]
    assert b["mean_confidence"] < a["mean_confidence"]
    assert sum(b["reliability"]["count"]) == len(small)


def test_cli_scores_several_checkpoints_in_one_table(small, tmp_path, capsys):
    small.save(tmp_path / "w.npz")
    paths = []
    for k, mode in enumerate(("standard", "occlusion_aug")):
        torch.manual_seed(k)
        model = DualStreamGCN(ModelConfig.small(), 3)
        paths.append(str(tmp_path / f"{mode}.safetensors"))
        save_checkpoint(paths[-1], model, {"classes": list(small.classes), "layout": "hri53",
                                           "model_config": model.config.to_dict(), "train_config": {"mode": mode}})
    out = tmp_path / "t6"
    assert main(["--data", str(tmp_path / "w.npz"), "--out", str(out), "--checkpoint", *paths,
                 "--realizations", "1"]) == 0
    printed = capsys.readouterr().out
    assert "| Standard |" in printed and "| Occlusion Aug. |" in printed
    report = json.loads((out / "eval.json").read_text())
    assert [m["row"] for m in report["models"]] == ["standard", "occlusion_aug"]
    assert "result" not in report
    assert (out / "masking_curves.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "reliability_1.png").exists()


def test_per_class_summary_counts_confidently_wrong_windows():
    from sg.recognition.evaluate import per_class_summary

    probs = np.array([[0.9, 0.1], [0.2, 0.8], [0.6, 0.4], [0.75, 0.25]])
    labels = np.array([0, 0, 1, 1])
    s = per_class_summary(probs, labels, ("a", "b"), threshold=0.7)
    assert s["per_class"]["a"] == {"windows": 2, "accuracy": 0.5, "confident_wrong": 0.5}   # 0.8 for b is acted on
    assert s["per_class"]["b"] == {"windows": 2, "accuracy": 0.0, "confident_wrong": 0.5}   # 0.6 is below it
    assert s["all"] == {"windows": 4, "accuracy": 0.25, "confident_wrong": 0.5}


def test_cli_reports_per_class_accuracy_and_confidently_wrong(small, tmp_path, capsys):
    torch.manual_seed(0)
    model = DualStreamGCN(ModelConfig.small(), len(small.classes))
    ckpt = tmp_path / "m.safetensors"
    save_checkpoint(ckpt, model, {"classes": list(small.classes), "layout": "hri53", "model_config": model.config.to_dict()})
    small.save(tmp_path / "w.npz")
    assert main(["--data", str(tmp_path / "w.npz"), "--out", str(tmp_path / "ev"), "--checkpoint", str(ckpt),
                 "--realizations", "1", "--threads", "1"]) == 0
    report = json.loads((tmp_path / "ev" / "eval.json").read_text())
    rows = report["calibration"]["per_class"]["per_class"]
    assert set(rows) == set(small.classes) and sum(r["windows"] for r in rows.values()) == len(small)
    md = (tmp_path / "ev" / "eval.md").read_text()
    assert "confidently wrong" in md and "| **all** |" in md
