"""Training: learns a constructed task (and not shuffled labels), occlusion training helps under
hand masking, losses, determinism, resume, head-only warm-up, CLI."""

import json

import numpy as np
import pytest
import torch

from sg.recognition.bench import synthetic_dataset
from sg.recognition.checkpoint import load_checkpoint, load_model, read_metadata
from sg.recognition.evaluate import predict_dataset
from sg.recognition.losses import consistency_loss, consistency_ramp, supervised_loss, total_loss
from sg.recognition.model import DualStreamGCN, ModelConfig
from sg.recognition.train import TrainConfig, TrainConfigError, main, train
from sg.recognition.windows import WindowDataset



HELD_OUT = "s03"


@pytest.fixture(scope="module")
def data():
    ds = synthetic_dataset(num_classes=5, subjects=4, clips_per_class=4, frames=40, seed=0)
    return ds.subset(ds.subject != HELD_OUT), ds.subset(ds.subject == HELD_OUT)


def _cfg(**kw):
    base = dict(epochs=8, batch_size=32, warmup_epochs=1, model=ModelConfig.small(), precision="fp32", threads=1)
    return TrainConfig(**(base | kw))


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory):
    train_ds, _ = data
    root = tmp_path_factory.mktemp("trained")
    rng = np.random.default_rng(0)
    shuffled = WindowDataset(train_ds.body, train_ds.hands, train_ds.face, rng.permutation(train_ds.label),
                             train_ds.subject, train_ds.clip, train_ds.classes, train_ds.image_size)
    return {
        "standard": load_model(train(train_ds, _cfg(mode="standard"), root / "std", progress=False))[0],
        "shuffled": load_model(train(shuffled, _cfg(mode="standard"), root / "shuf", progress=False))[0],
        "occlusion_aug": load_model(train(train_ds, _cfg(mode="occlusion_aug", epochs=12), root / "aug", progress=False))[0],
    }


def _acc(model, ds, column="clean", seed=0):
    return float((predict_dataset(model, ds, column=column, seed=seed) == ds.label).mean())


@pytest.mark.slow
def test_learns_held_out_subject_but_not_shuffled_labels(data, trained):
    _, test = data
    assert _acc(trained["standard"], test) >= 0.8
    assert _acc(trained["shuffled"], test) <= 0.45          # chance is 0.2


@pytest.mark.slow
def test_occlusion_augmentation_beats_standard_under_hand_masking(data, trained):
    _, test = data
    std = np.mean([_acc(trained["standard"], test, "hand", s) for s in range(3)])
    aug = np.mean([_acc(trained["occlusion_aug"], test, "hand", s) for s in range(3)])
    assert aug >= std + 0.15, (std, aug)
    assert _acc(trained["occlusion_aug"], test) >= 0.7


def test_losses():
    torch.manual_seed(0)
    logits = tuple(torch.randn(8, 5) for _ in range(3))
    y = torch.randint(0, 5, (8,))
    assert float(consistency_loss(logits[0], logits[0].clone())) == pytest.approx(0.0, abs=1e-6)
    assert float(consistency_loss(logits[0], logits[1])) > 0
    assert consistency_ramp(0) == 0 and consistency_ramp(10) == 0.5 and consistency_ramp(40) == 1
    sup = supervised_loss(logits, y)
    std, _ = total_loss("standard", logits, None, y, 0)
    aug, parts = total_loss("occlusion_aug", logits, logits, y, 0)
    assert float(std) == pytest.approx(float(sup)) and float(aug) == pytest.approx(1.5 * float(sup))
    cons, parts = total_loss("occlusion_consistency", logits, tuple(x.flip(0) for x in logits), y, 20)
    assert parts["cons"] > 0 and float(cons) == pytest.approx(parts["clean"] + 0.5 * parts["occ"] + 0.5 * parts["cons"], rel=1e-5)
    # stop-gradient through the clean view
    clean = torch.randn(4, 5, requires_grad=True)
    occ = torch.randn(4, 5, requires_grad=True)
    consistency_loss(clean, occ).backward()
    assert clean.grad is None and occ.grad is not None


def test_deterministic_and_resumable(data, tmp_path):
    train_ds = data[0].subset(np.arange(0, len(data[0]), 3))
    cfg = _cfg(epochs=2, mode="occlusion_consistency")
    a = read_metadata(train(train_ds, cfg, tmp_path / "a", progress=False))
    b = read_metadata(train(train_ds, cfg, tmp_path / "b", progress=False))
    assert a["weights_sha256"] == b["weights_sha256"]
    partial = train(train_ds, cfg, tmp_path / "c", progress=False, stop_after=1)
    assert partial.name == "last.safetensors" and read_metadata(partial)["epochs_done"] == 1
    c = read_metadata(train(train_ds, cfg, tmp_path / "c", progress=False))
    assert c["weights_sha256"] == a["weights_sha256"] and c["epochs_done"] == 2
    assert a["classes"] == list(train_ds.classes) and a["layout"] == "hri53" and a["dataset_sha256"] == train_ds.sha256()
    assert len(a["history"]) == 2 and "command" in a
    with pytest.raises(TrainConfigError, match="resume"):
        train(train_ds, _cfg(epochs=3), tmp_path / "c", progress=False)


def test_head_only_warmup_and_init_model(data, tmp_path):
    train_ds = data[0].subset(np.arange(0, len(data[0]), 3))
    torch.manual_seed(1)
    model = DualStreamGCN(ModelConfig.small(), len(train_ds.classes))
    before = {n: p.detach().clone() for n, p in model.named_parameters()}
    train(train_ds, _cfg(epochs=1, freeze_backbone_epochs=1), tmp_path / "f", init_model=model, progress=False)
    heads = {n for n, _ in model.named_parameters() if n.split(".")[0] in ("fused_head", "body_head", "hand_head")}
    for n, p in model.named_parameters():
        changed = not torch.equal(p.detach(), before[n])
        assert changed == (n in heads), n
    state, _ = load_checkpoint(tmp_path / "f" / "model.safetensors")
    assert torch.equal(state["fused_head.weight"], model.fused_head.weight.detach())


def test_class_subset_and_errors(data, tmp_path):
    train_ds, _ = data
    path = train(train_ds, _cfg(epochs=1, classes=("class_0", "class_2")), tmp_path / "sub", progress=False)
    assert read_metadata(path)["classes"] == ["class_0", "class_2"]
    with pytest.raises(TrainConfigError, match="class_9"):
        train(train_ds, _cfg(epochs=1, classes=("class_9",)), tmp_path / "bad", progress=False)
    with pytest.raises(TrainConfigError, match="mode"):
        TrainConfig(mode="fancy")


def test_cli(data, tmp_path, capsys):
    train_ds, _ = data
    train_ds.subset(np.arange(64)).save(tmp_path / "w.npz")
    rc = main(["--data", str(tmp_path / "w.npz"), "--out", str(tmp_path / "run"), "--config", "small", "--epochs", "1",
               "--batch-size", "16", "--quiet", "--precision", "fp32", "--threads", "1"])
    assert rc == 0
    assert json.loads(capsys.readouterr().out)["epochs_done"] == 1
    train_ds.subset(np.arange(64, 96)).save(tmp_path / "w2.npz")     # several files are joined
    assert main(["--data", str(tmp_path / "w.npz"), str(tmp_path / "w2.npz"), "--out", str(tmp_path / "two"),
                 "--config", "small", "--epochs", "1", "--batch-size", "16", "--quiet", "--precision", "fp32",
                 "--threads", "1", "--occlusion-modes", "hand", "lost_hand"]) == 0
    two = read_metadata(json.loads(capsys.readouterr().out)["checkpoint"])
    assert two["dataset_size"] == 96 and two["dataset_path"].endswith("w2.npz")
    assert two["train_config"]["occlusion"]["modes"] == ["hand", "lost_hand"]
    assert main(["--data", str(tmp_path / "w.npz"), "--out", str(tmp_path / "r3"), "--quiet",
                 "--occlusion-modes", "elbow"]) == 2
    assert "--occlusion-modes" in capsys.readouterr().err
    (tmp_path / "broken.npz").write_bytes(b"not a zip")
    assert main(["--data", str(tmp_path / "broken.npz"), "--out", str(tmp_path / "r2"), "--quiet"]) == 2
    assert "broken.npz" in capsys.readouterr().err


def test_validation_fits_and_stores_a_temperature_and_init_is_recorded(data, tmp_path):
    train_ds, val_ds = data
    first = train(train_ds.subset(np.arange(0, len(train_ds), 3)), _cfg(epochs=1), tmp_path / "a", val=val_ds,
                  progress=False)
    meta = read_metadata(first)
    t, cal = meta["temperature"], meta["calibration"]
    assert 0.05 <= t <= 20 and cal["val_subjects"] == [HELD_OUT] and cal["windows"] == len(val_ds)
    assert cal["bins"] == 15 and 0 <= cal["ece_after"] <= 1 and cal["ece_after"] <= cal["ece_before"] + 1e-9
    assert cal["nll_after"] <= cal["nll_before"] + 1e-9
    assert meta["val_subjects"] == [HELD_OUT] and (tmp_path / "a" / "reliability.png").is_file()
    # fine-tuning from it: the initial weights are recorded
    second = train(train_ds.subset(np.arange(1, len(train_ds), 3)), _cfg(epochs=1), tmp_path / "b", init_from=first,
                   progress=False)
    m2 = read_metadata(second)
    assert m2["init_from"] == str(first) and m2["init_weights_sha256"] == meta["weights_sha256"]
    assert "temperature" not in m2   # no validation windows, no calibration: T = 1


def test_cli_init_option(data, tmp_path, capsys):
    train_ds, val_ds = data
    WindowDataset.concat([train_ds.subset(np.arange(48)), val_ds.subset(np.arange(24))]).save(tmp_path / "w.npz")
    args = ["--data", str(tmp_path / "w.npz"), "--config", "small", "--epochs", "1", "--batch-size", "16", "--quiet",
            "--precision", "fp32", "--threads", "1", "--val-subjects", HELD_OUT]
    assert main(args + ["--out", str(tmp_path / "r1")]) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["temperature"] is not None and first["ece_after"] is not None
    assert main(args + ["--out", str(tmp_path / "r2"), "--init", first["checkpoint"]]) == 0
    meta = read_metadata(json.loads(capsys.readouterr().out)["checkpoint"])
    assert meta["init_from"] == first["checkpoint"] and "--init" in meta["command"]


def test_device_setting_is_checked_and_recorded(data, tmp_path):
    train_ds, _ = data
    with pytest.raises(TrainConfigError, match="device"):
        TrainConfig(device="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(TrainConfigError, match="no CUDA device"):
            train(train_ds, _cfg(epochs=1, device="cuda"), tmp_path / "gpu", progress=False)
    path = train(train_ds, _cfg(epochs=1, device="auto"), tmp_path / "auto", progress=False)
    expected = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "cpu"
    assert read_metadata(path)["device"] == expected
