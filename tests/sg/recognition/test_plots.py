"""Figures of training and evaluation: PNGs that open, identical bytes for identical inputs, and the
hooks in sg.recognition.train and sg.recognition.evaluate that write and embed them."""

import math

import cv2
import numpy as np
import pytest
import torch

from sg.recognition.bench import synthetic_dataset
from sg.recognition.checkpoint import save_checkpoint
from sg.recognition.evaluate import (
    COLUMN_TITLES,
    COLUMNS,
    MASKING_NAME,
    MODE_TITLES,
    aggregate_loso,
    main as evaluate_main,
    masking_figure,
)
from sg.recognition.model import DualStreamGCN, ModelConfig
from sg.recognition.plots import masking_curves, training_curves
from sg.recognition.train import CURVES_NAME, TrainConfig, train


def _opens(path, min_size=(200, 150)):
    """A non-empty PNG that OpenCV decodes, at least ``min_size`` (width, height) pixels."""
    assert path.stat().st_size > 1000 and path.read_bytes()[:4] == b"\x89PNG"
    image = cv2.imread(str(path))
    assert image is not None and image.shape[1] >= min_size[0] and image.shape[0] >= min_size[1]
    return image


def _history(n=6):
    return [{"epoch": e + 1, "loss": 2.0 / (e + 1), "train_acc": 1 - 0.8 / (e + 1), "val_acc": 1 - 0.9 / (e + 1),
             "seconds": 0.1 * e} for e in range(n)]


def _table():
    def row(base, drop):
        cols = {c: {"mean": base - drop * (ratio or 0.3 if mode else 0.0), "std": 0.01, "values": []}
                for c, (mode, ratio) in COLUMNS.items()}
        return cols | {"per_fold_clean": {"s00": base - 0.02, "s01": base + 0.02}, "folds": 2}
    return {"standard": row(0.95, 0.5), "occlusion_consistency": row(0.96, 0.2)}


def test_training_curves_are_a_deterministic_png(tmp_path):
    training_curves(tmp_path / "a.png", _history(), title="standard")
    training_curves(tmp_path / "b.png", _history(), title="standard")
    _opens(tmp_path / "a.png")
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()
    training_curves(tmp_path / "c.png", _history(7), title="standard")
    assert (tmp_path / "c.png").read_bytes() != (tmp_path / "a.png").read_bytes()
    # No validation, a NaN loss, no history at all: still a figure.
    rows = [{k: v for k, v in r.items() if k != "val_acc"} for r in _history()]
    rows[2]["loss"] = math.nan
    training_curves(tmp_path / "d.png", rows)
    training_curves(tmp_path / "e.png", [])
    _opens(tmp_path / "d.png")
    _opens(tmp_path / "e.png")
    assert not list(tmp_path.glob(".*"))   # atomic writes leave no temporary files


def test_masking_curves_are_a_deterministic_png(tmp_path):
    masking_curves(tmp_path / "a.png", _table(), COLUMNS, COLUMN_TITLES, MODE_TITLES, title="LOSO")
    masking_curves(tmp_path / "b.png", _table(), COLUMNS, COLUMN_TITLES, MODE_TITLES, title="LOSO")
    _opens(tmp_path / "a.png")
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()
    one = {"standard": {k: v for k, v in _table()["standard"].items() if k != "per_fold_clean"}}
    one["standard"]["r60"] = {"mean": math.nan, "std": math.nan}
    masking_curves(tmp_path / "c.png", one, COLUMNS)
    masking_curves(tmp_path / "d.png", {}, COLUMNS)
    _opens(tmp_path / "c.png")
    _opens(tmp_path / "d.png")


def test_masking_figure_draws_an_aggregated_loso_table(tmp_path):
    def fold(mode, subject, n, clean, occluded):
        return {"mode": mode, "subject": subject,
                "counts": {"n": n, "clean": [clean], **{c: list(occluded) for c in COLUMNS if c != "clean"}}}
    table = aggregate_loso([fold("standard", "a", 10, 9, (5, 6, 7)), fold("standard", "b", 30, 15, (15, 15, 15)),
                            fold("occlusion_aug", "a", 10, 10, (8, 8, 9)), fold("occlusion_aug", "b", 30, 25, (20, 21, 22))],
                           ["standard", "occlusion_aug"])
    path = masking_figure(tmp_path, table, "two folds")
    assert path == tmp_path / MASKING_NAME
    _opens(path)


@pytest.fixture(scope="module")
def small():
    return synthetic_dataset(num_classes=3, subjects=2, clips_per_class=2, frames=32, seed=3)


def test_training_writes_its_curves_beside_the_checkpoint(small, tmp_path):
    cfg = TrainConfig(epochs=2, batch_size=16, warmup_epochs=1, model=ModelConfig.small(), precision="fp32",
                      threads=1)
    train(small, cfg, tmp_path / "a", progress=False)
    _opens(tmp_path / "a" / CURVES_NAME)
    # Partial training (a resume point) draws nothing yet.
    train(small, cfg, tmp_path / "b", progress=False, stop_after=1)
    assert not (tmp_path / "b" / CURVES_NAME).exists()


def test_evaluate_cli_writes_and_embeds_the_masking_curves(small, tmp_path, capsys):
    torch.manual_seed(0)
    model = DualStreamGCN(ModelConfig.small(), 3)
    ckpt = tmp_path / "m.safetensors"
    save_checkpoint(ckpt, model, {"classes": list(small.classes), "layout": "hri53",
                                  "model_config": model.config.to_dict()})
    small.save(tmp_path / "w.npz")
    out = tmp_path / "ev"
    assert evaluate_main(["--data", str(tmp_path / "w.npz"), "--out", str(out), "--checkpoint", str(ckpt),
                          "--realizations", "1"]) == 0
    capsys.readouterr()
    _opens(out / MASKING_NAME)
    md = (out / "eval.md").read_text()
    assert f"]({MASKING_NAME})" in md and "](reliability.png)" in md
    first = (out / MASKING_NAME).read_bytes()
    assert evaluate_main(["--data", str(tmp_path / "w.npz"), "--out", str(out), "--checkpoint", str(ckpt),
                          "--realizations", "1"]) == 0
    assert (out / MASKING_NAME).read_bytes() == first   # the same model and seed: the same figure
    image = cv2.imread(str(out / MASKING_NAME))
    assert np.ptp(image) > 0
