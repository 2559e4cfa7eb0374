"""Training of the dual-stream recognizer (``python -m sg.recognition.train``; Python API ``train``).

Per batch: window-normalise (precomputed once for the dataset), weak augmentation, the clean
view's channels, a structured corruption of the same augmented windows with the channels
recomputed, then ONE forward pass over both views stacked, and the Eq. 5 objective of the
chosen mode. SGD (momentum 0.9, wd 1e-4), lr 0.05 with a 5-epoch linear warm-up into a
per-iteration cosine, batch 64, 80 epochs, seed 42 (Table 7). On CPUs with bf16 matrix
units the forward/backward runs under bf16 autocast (weights and optimizer stay float32).

Deterministic for a seed on one machine: batch order and augmentation are drawn from
generators seeded by (seed, epoch), so resuming from the last epoch checkpoint reproduces an
uninterrupted run. The output folder holds ``model.safetensors`` (final), ``last.safetensors``
+ ``last.optim.safetensors`` (resume point), ``history.json`` and, once training is done,
``training_curves.png`` (loss and accuracy per epoch, ``sg.recognition.plots``).

Calibration: with validation windows, the end of training fits the fused-logit temperature on
them (``sg.recognition.calibration``; NLL, 15-bin ECE before and after) and stores ``temperature`` and
``calibration`` in the final checkpoint's metadata, with the reliability diagram
``reliability.png`` beside it. ``--init CHECKPOINT`` fine-tunes from a checkpoint's weights
(recorded as ``init_from`` / ``init_weights_sha256``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from sg.core.cli import NameList, auto_threads, make_parser
from sg.core.io import atomic_write_text
from sg.core.skeleton import get_layout
from sg.recognition.checkpoint import CheckpointError, load_checkpoint, load_model, read_metadata, save_checkpoint
from sg.recognition.features import FeatureConfig, as_tensor, derive_channels, normalize
from sg.recognition.losses import TRAINING_MODES, LossConfig, total_loss
from sg.recognition.model import DualStreamGCN, ModelConfig
from sg.recognition.occlusion import MODES as OCCLUSION_MODES
from sg.recognition.occlusion import PAPER_MODES, OcclusionConfig, corrupt, weak_augment
from sg.recognition.windows import WindowDataset, WindowDatasetError

FINAL_NAME = "model.safetensors"
LAST_NAME = "last.safetensors"
OPTIM_NAME = "last.optim.safetensors"
CURVES_NAME = "training_curves.png"   # loss and accuracy per epoch (sg.recognition.plots), written after training


class TrainConfigError(ValueError):
    """A training configuration or its inputs are inconsistent; the message names the field."""


@dataclass(frozen=True)
class TrainConfig:
    """Training hyperparameters; defaults are the paper's (Table 7)."""

    mode: str = "occlusion_aug"
    epochs: int = 80
    batch_size: int = 64
    lr: float = 0.05
    momentum: float = 0.9
    weight_decay: float = 1e-4
    warmup_epochs: int = 5
    seed: int = 42
    freeze_backbone_epochs: int = 0          # train only the heads for the first N epochs
    precision: str = "auto"                  # "auto" | "bf16" | "fp32"
    device: str = "auto"                     # "auto" (CUDA when present, else CPU) | "cpu" | "cuda"
    threads: int = 0                         # torch threads; 0 = auto (1 on a loaded machine, else torch's default)
    classes: tuple[str, ...] | None = None   # train on these classes only (dataset order kept)
    model: ModelConfig = field(default_factory=ModelConfig.paper)
    loss: LossConfig = field(default_factory=LossConfig)
    occlusion: OcclusionConfig = field(default_factory=OcclusionConfig)
    features: FeatureConfig = field(default_factory=FeatureConfig)

    def __post_init__(self) -> None:
        if self.mode not in TRAINING_MODES:
            raise TrainConfigError(f"TrainConfig.mode: {self.mode!r} is not one of {list(TRAINING_MODES)}")
        if self.precision not in ("auto", "bf16", "fp32"):
            raise TrainConfigError(f"TrainConfig.precision: {self.precision!r} is not auto, bf16 or fp32")
        if self.device not in ("auto", "cpu", "cuda"):
            raise TrainConfigError(f"TrainConfig.device: {self.device!r} is not auto, cpu or cuda")
        for name in ("epochs", "batch_size"):
            if getattr(self, name) < 1:
                raise TrainConfigError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.lr <= 0:
            raise TrainConfigError(f"TrainConfig.lr must be > 0, got {self.lr}")

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        d = asdict(self)
        d["model"] = self.model.to_dict()
        d["classes"] = list(self.classes) if self.classes is not None else None
        return d


def resolve_device(name: str) -> torch.device:
    """``auto`` -> CUDA when a GPU is visible, else CPU; ``cuda`` without a GPU is an error."""
    if name == "cuda" and not torch.cuda.is_available():
        raise TrainConfigError("TrainConfig.device: 'cuda' requested but torch sees no CUDA device "
                               f"(torch {torch.__version__}, built for CUDA {torch.version.cuda})")
    return torch.device("cuda" if name == "cuda" or (name == "auto" and torch.cuda.is_available()) else "cpu")


def bf16_supported() -> bool:
    """Whether this CPU has bf16 matrix units (AMX or AVX512-BF16) that make autocast pay off."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return " amx_bf16" in flags or " avx512_bf16" in flags


def use_bf16(precision: str, device: torch.device = torch.device("cpu")) -> bool:
    """Resolve the precision setting (auto: bf16 on a bf16-capable GPU or an AMX / AVX512-BF16 CPU)."""
    if device.type == "cuda":
        return precision == "bf16" or (precision == "auto" and torch.cuda.is_bf16_supported())
    return precision == "bf16" or (precision == "auto" and bf16_supported())


def select_classes(dataset: WindowDataset, classes: tuple[str, ...] | None) -> WindowDataset:
    """Keep only windows of ``classes`` and re-index labels; unknown names are an error."""
    if classes is None:
        return dataset
    unknown = [c for c in classes if c not in dataset.classes]
    if unknown:
        raise TrainConfigError(f"TrainConfig.classes: {unknown} not in the dataset's classes {list(dataset.classes)}")
    old_to_new = np.full(len(dataset.classes), -1, np.int64)
    for new, name in enumerate(classes):
        old_to_new[dataset.classes.index(name)] = new
    keep = old_to_new[dataset.label] >= 0
    sub = dataset.subset(keep)
    return WindowDataset(sub.body, sub.hands, sub.face, old_to_new[sub.label], sub.subject, sub.clip, tuple(classes),
                         sub.image_size, sub.meta)


def lr_at(step: int, steps_per_epoch: int, config: TrainConfig) -> float:
    """Linear warm-up for ``warmup_epochs``, then cosine to 0, per iteration."""
    total = config.epochs * steps_per_epoch
    warm = min(config.warmup_epochs * steps_per_epoch, total)
    if step < warm:
        return config.lr * (step + 1) / warm
    progress = (step - warm) / max(1, total - warm)
    return 0.5 * config.lr * (1.0 + math.cos(math.pi * progress))


class Prepared:
    """A dataset normalised once into tensors (the per-window normalisation is deterministic)."""

    def __init__(self, dataset: WindowDataset, features: FeatureConfig):
        self.body, self.hands = normalize(as_tensor(dataset.body), as_tensor(dataset.hands), features)
        self.face = as_tensor(dataset.face)
        self.label = torch.as_tensor(dataset.label, dtype=torch.long)

    def __len__(self) -> int:
        return int(self.label.shape[0])


def training_views(data: Prepared, idx: torch.Tensor, config: TrainConfig, gen: torch.Generator, layout,
                   with_occluded: bool) -> tuple[tuple[torch.Tensor, torch.Tensor, torch.Tensor], int]:
    """Model inputs for a batch: clean view, then (optionally) its corrupted view stacked below."""
    body, hands, face = weak_augment(data.body[idx], data.hands[idx], data.face[idx], layout, gen, config.occlusion)
    if with_occluded:
        cb, ch = corrupt(body, hands, layout, gen, config.occlusion)
        body, hands, face = torch.cat([body, cb]), torch.cat([hands, ch]), torch.cat([face, face])
    return derive_channels(body, hands, face, layout, config.features), len(idx)


def train_step(model: DualStreamGCN, optimizer: torch.optim.Optimizer, data: Prepared, idx: torch.Tensor,
               config: TrainConfig, gen: torch.Generator, epoch: int = 0, device: torch.device = torch.device("cpu"),
               bf16: bool = False) -> tuple[dict, torch.Tensor, torch.Tensor]:
    """One optimizer step on a batch, both views in one forward pass; the loss parts, clean fused logits, labels."""
    with_occ = config.mode != "standard"
    feats, b = training_views(data, idx, config, gen, model.layout, with_occ)   # on the CPU: same draws anywhere
    y = data.label[idx].to(device)
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
        fused, body_l, hand_l = model(*(f.to(device, non_blocking=True) for f in feats))
    clean = (fused[:b], body_l[:b], hand_l[:b])
    occ = (fused[b:], body_l[b:], hand_l[b:]) if with_occ else None
    loss, parts = total_loss(config.mode, clean, occ, y, epoch, config.loss)
    if not math.isfinite(parts["total"]):
        raise FloatingPointError(f"training diverged: loss {parts['total']}")
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    return parts, clean[0].detach(), y


def _set_head_only(model: DualStreamGCN, frozen: bool) -> None:
    for p in model.backbone_parameters():
        p.requires_grad_(not frozen)
    if frozen:
        model.eval()                      # backbone BN statistics stay fixed too
        for h in model.heads():
            h.train()
    else:
        model.train()


def _atomic_json(path: Path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2))


def _save_optimizer(path: Path, model: DualStreamGCN, optimizer: torch.optim.SGD, meta: dict) -> None:
    names = {id(p): n for n, p in model.named_parameters()}
    buffers = {}
    for group in optimizer.param_groups:
        for p in group["params"]:
            buf = optimizer.state.get(p, {}).get("momentum_buffer")
            if buf is not None:
                buffers["momentum/" + names[id(p)]] = buf
    save_checkpoint(path, buffers, meta)


def _load_optimizer(path: Path, model: DualStreamGCN, optimizer: torch.optim.SGD) -> None:
    state, _ = load_checkpoint(path)
    params = dict(model.named_parameters())
    for key, buf in state.items():
        name = key.removeprefix("momentum/")
        if name not in params:
            raise CheckpointError(f"{path}: momentum buffer for unknown parameter {name!r}")
        optimizer.state[params[name]]["momentum_buffer"] = buf.to(params[name].device, copy=True)


def evaluate_prepared(model: DualStreamGCN, data: Prepared, layout, features: FeatureConfig, batch_size: int = 256,
                      bf16: bool = False) -> float:
    """Top-1 fused accuracy on a prepared (clean) dataset, on the model's device."""
    was = model.training
    model.eval()
    correct = 0
    device = next(model.parameters()).device
    with torch.inference_mode(), torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
        for s in range(0, len(data), batch_size):
            sl = slice(s, s + batch_size)
            feats = derive_channels(data.body[sl], data.hands[sl], data.face[sl], layout, features)
            logits = model(*(f.to(device) for f in feats))[0]
            correct += int((logits.argmax(-1).cpu() == data.label[sl]).sum())
    model.train(was)
    return correct / max(1, len(data))


def train(dataset: WindowDataset, config: TrainConfig = TrainConfig(), out_dir: str | os.PathLike = "runs/train",
          *, val: WindowDataset | None = None, init_model: DualStreamGCN | None = None,
          init_from: str | os.PathLike | None = None, resume: bool = True, progress: bool = True,
          extra_metadata: dict | None = None, stop_after: int | None = None) -> Path:
    """Train a model and return the path of the final checkpoint.

    ``init_model`` (e.g. a classifier already expanded by ``sg.adaptation.adapt``) or ``init_from`` (a
    checkpoint path) initialise the weights instead of the seed; their architecture wins over
    ``config.model``. ``freeze_backbone_epochs`` trains only the heads at first. ``stop_after``
    ends this call after that many epochs, leaving the resume point (returns ``last.safetensors``);
    calling again with the same arguments continues exactly where it stopped.
    """
    threads_before = torch.get_num_threads()
    torch.set_num_threads(config.threads if config.threads > 0 else auto_threads())
    try:
        return _train(dataset, config, Path(out_dir), val, init_model, init_from, resume, progress, extra_metadata,
                      stop_after)
    finally:
        torch.set_num_threads(threads_before)


def _train(dataset: WindowDataset, config: TrainConfig, out: Path, val: WindowDataset | None,
           init_model: DualStreamGCN | None, init_from, resume: bool, progress: bool, extra_metadata: dict | None,
           stop_after: int | None) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    dataset = select_classes(dataset, config.classes)
    if val is not None:
        val = select_classes(val, config.classes if config.classes is not None else dataset.classes)
    if len(dataset) < 2:
        raise TrainConfigError(f"training needs at least 2 windows, got {len(dataset)}")
    num_classes = len(dataset.classes)

    torch.manual_seed(config.seed)
    init_info: dict = {}
    if init_from is not None:
        init_model, init_meta = load_model(init_from)
        init_info = {"init_from": str(init_from), "init_weights_sha256": init_meta["weights_sha256"]}
        if list(init_meta["classes"]) != list(dataset.classes):
            raise TrainConfigError(f"init_from {init_from}: classes {init_meta['classes']} differ from the dataset's "
                                   f"{list(dataset.classes)} (expand the heads first, e.g. with sg.adaptation.adapt)")
    if init_model is not None:
        if init_model.num_classes != num_classes:
            raise TrainConfigError(f"init_model has {init_model.num_classes} classes, the dataset {num_classes}")
        config = replace(config, model=init_model.config)
        model = init_model
    else:
        model = DualStreamGCN(config.model, num_classes)
    layout = get_layout(config.model.layout)
    if dataset.body.shape[2] != layout.body.num_joints:
        raise TrainConfigError(f"dataset field 'body' has {dataset.body.shape[2]} joints, layout {layout.name!r} "
                               f"needs {layout.body.num_joints}")

    device = resolve_device(config.device)
    bf16 = use_bf16(config.precision, device)
    model.to(device)
    optimizer = torch.optim.SGD(model.parameters(), lr=config.lr, momentum=config.momentum,
                                weight_decay=config.weight_decay)
    data = Prepared(dataset, config.features)
    val_data = Prepared(val, config.features) if val is not None and len(val) else None
    n = len(data)
    bs = min(config.batch_size, n)
    steps_per_epoch = n // bs                 # drop the ragged last batch (BatchNorm needs > 1 sample)

    base_meta = {
        "classes": list(dataset.classes), "layout": layout.name, "model_config": config.model.to_dict(),
        "feature_config": asdict(config.features), "window": dataset.window, "stride": 8,
        "train_config": config.to_dict(), "dataset_sha256": dataset.sha256(), "dataset_size": n,
        "image_size": list(dataset.image_size), "command": " ".join(shlex.quote(a) for a in sys.argv),
        "torch": torch.__version__, "precision": "bf16" if bf16 else "fp32", "threads": torch.get_num_threads(),
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
    }
    if dataset.meta.get("source"):
        base_meta["dataset_source"] = dataset.meta["source"]
    for key in ("label_rule", "idle_rule", "cut"):
        if dataset.meta.get(key):
            base_meta[f"dataset_{key}"] = dataset.meta[key]
    base_meta.update(init_info)
    if val is not None and len(val):
        base_meta["val_subjects"] = sorted(set(val.subject.tolist()))
    base_meta.update(extra_metadata or {})

    base_meta = json.loads(json.dumps(base_meta))      # what the file will hold (tuples become lists)
    history: list[dict] = []
    start_epoch = 0
    last = out / LAST_NAME
    if resume and last.exists():
        meta = read_metadata(last)
        # Threads and device change the speed, not the run: a resume may use other ones.
        same_config = ({k: v for k, v in meta.get("train_config", {}).items() if k not in ("threads", "device")}
                       == {k: v for k, v in base_meta["train_config"].items() if k not in ("threads", "device")})
        if meta.get("dataset_sha256") != base_meta["dataset_sha256"] or not same_config:
            raise TrainConfigError(f"{last}: resume point was written for another dataset or config; "
                                   f"use a new output folder or --no-resume")
        state, meta = load_checkpoint(last, layout.name)
        model.load_state_dict({k: v.to(device) for k, v in state.items()})
        _load_optimizer(out / OPTIM_NAME, model, optimizer)
        history = list(meta.get("history", []))
        start_epoch = int(meta["epochs_done"])

    model.train()
    end_epoch = config.epochs if stop_after is None else min(config.epochs, start_epoch + max(0, stop_after))
    for epoch in range(start_epoch, end_epoch):
        _set_head_only(model, epoch < config.freeze_backbone_epochs)
        order = torch.from_numpy(np.random.default_rng([config.seed, epoch]).permutation(n))
        gen = torch.Generator().manual_seed(config.seed * 100_003 + epoch)
        sums = {"loss": 0.0, "correct": 0, "seen": 0}
        t0 = time.perf_counter()
        bar = range(steps_per_epoch)
        if progress:
            from tqdm import tqdm
            bar = tqdm(bar, desc=f"epoch {epoch + 1}/{config.epochs}", leave=False, dynamic_ncols=True)
        for it in bar:
            for g in optimizer.param_groups:
                g["lr"] = lr_at(epoch * steps_per_epoch + it, steps_per_epoch, config)
            idx = order[it * bs:(it + 1) * bs]
            try:
                parts, fused, y = train_step(model, optimizer, data, idx, config, gen, epoch, device, bf16)
            except FloatingPointError as exc:
                raise FloatingPointError(f"{exc} (epoch {epoch + 1}, step {it})") from None
            sums["loss"] += parts["total"] * len(idx)
            sums["correct"] += int((fused.argmax(-1) == y).sum())
            sums["seen"] += len(idx)
            if progress:
                bar.set_postfix(loss=f"{sums['loss'] / sums['seen']:.3f}", acc=f"{sums['correct'] / sums['seen']:.3f}")
        dt = time.perf_counter() - t0
        row = {"epoch": epoch + 1, "loss": sums["loss"] / max(1, sums["seen"]),
               "train_acc": sums["correct"] / max(1, sums["seen"]), "seconds": dt,
               "windows_per_s": sums["seen"] / dt if dt > 0 else float("nan"),
               "lr_end": optimizer.param_groups[0]["lr"]}
        if val_data is not None:
            row["val_acc"] = evaluate_prepared(model, val_data, layout, config.features, bf16=bf16)
        history.append(row)
        if progress:
            extra = f" val_acc {row['val_acc']:.3f}" if "val_acc" in row else ""
            print(f"epoch {epoch + 1}/{config.epochs}: loss {row['loss']:.4f} train_acc {row['train_acc']:.3f}"
                  f"{extra} ({row['windows_per_s']:.1f} windows/s)", file=sys.stderr)
        meta = dict(base_meta, history=history, epochs_done=epoch + 1)
        _set_head_only(model, False)
        save_checkpoint(last, model, meta)
        _save_optimizer(out / OPTIM_NAME, model, optimizer, {"classes": meta["classes"], "layout": layout.name,
                                                              "model_config": meta["model_config"]})
        _atomic_json(out / "history.json", history)

    if end_epoch < config.epochs:
        return last
    final_meta = dict(base_meta, history=history, epochs_done=config.epochs)
    model.cpu()                                    # calibration and the saved model run on the CPU
    bf16 = use_bf16(config.precision)
    if val_data is not None:
        final_meta["val_acc"] = evaluate_prepared(model, val_data, layout, config.features, bf16=bf16)
        from sg.recognition.calibration import calibrate_model
        final_meta.update(calibrate_model(model, val, config.features, diagram=out / "reliability.png",
                                          title=f"held out {', '.join(sorted(set(val.subject.tolist())))}: "
                                                f"{len(val)} windows"))
        if progress:
            c = final_meta["calibration"]
            print(f"calibration: temperature {final_meta['temperature']:.3f}, ECE {100 * c['ece_before']:.2f}% -> "
                  f"{100 * c['ece_after']:.2f}% on {c['windows']} validation windows", file=sys.stderr)
    model.eval()
    final = out / FINAL_NAME
    save_checkpoint(final, model, final_meta)
    from sg.recognition.plots import training_curves
    training_curves(out / CURVES_NAME, history, title=f"{config.mode}: {len(dataset)} training windows, "
                                                      f"{len(final_meta['classes'])} classes")
    return final


def _parse_classes(value: str, dataset: WindowDataset) -> tuple[str, ...] | None:
    if not value:
        return None
    if value.isdigit():
        k = int(value)
        if not 2 <= k <= len(dataset.classes):
            raise TrainConfigError(f"--classes {k}: need 2..{len(dataset.classes)} classes")
        return dataset.classes[:k]
    return tuple(c.strip() for c in value.split(",") if c.strip())


def _occlusion_config(modes: list[str]) -> OcclusionConfig:
    try:
        return OcclusionConfig(modes=tuple(modes))
    except ValueError as exc:
        raise TrainConfigError(f"--occlusion-modes: {exc}") from exc


def build_parser() -> argparse.ArgumentParser:
    """The ``python -m sg.recognition.train`` argument parser."""
    d = TrainConfig()
    p = make_parser("python -m sg.recognition.train", "Train the SocioGesture dual-stream recognizer on an sg-windows/1 dataset "
                                            "(training defaults are the paper's Table 7; docs/protocols.md, P1).")
    p.add_argument("--data", required=True, nargs="+", default=argparse.SUPPRESS, metavar="NPZ",
                   help="training windows (.npz, format sg-windows/1); several files are joined (same classes)")
    p.add_argument("--out", required=True, default=argparse.SUPPRESS,
                   help="output folder: model.safetensors, last.* resume point, history.json")
    p.add_argument("--val", default=None, help="held-out windows (.npz) evaluated after every epoch; unset: none")
    p.add_argument("--val-subjects", default="", help="comma-separated subjects of --data held out for validation")
    p.add_argument("--mode", choices=TRAINING_MODES, default=d.mode,
                   help="standard (clean only), occlusion_aug (+0.5 corrupted view), occlusion_consistency (+KL term)")
    p.add_argument("--occlusion-modes", nargs="+", action=NameList, default=list(PAPER_MODES), metavar="MODE",
                   help=f"corruption modes of the occluded view, drawn uniformly per window, from "
                        f"{', '.join(OCCLUSION_MODES)} (sg.recognition.occlusion); default: the paper's four")
    p.add_argument("--classes", nargs="+", action=NameList, default=[], metavar="NAME",
                   help="classes to train, space- or comma-separated, or a count N for the first N of the dataset's "
                        "classes; unset: all of them")
    p.add_argument("--config", choices=("paper", "small"), default="paper", help="model size (paper: ~1.3 M params)")
    p.add_argument("--epochs", type=int, default=d.epochs, help="epochs")
    p.add_argument("--batch-size", type=int, default=d.batch_size, help="windows per batch")
    p.add_argument("--lr", type=float, default=d.lr, help="peak learning rate")
    p.add_argument("--momentum", type=float, default=d.momentum, help="SGD momentum")
    p.add_argument("--weight-decay", type=float, default=d.weight_decay, help="weight decay")
    p.add_argument("--warmup-epochs", type=int, default=d.warmup_epochs, help="linear lr warm-up")
    p.add_argument("--seed", type=int, default=d.seed, help="seed for init, order and augmentation")
    p.add_argument("--cons-warmup-epochs", type=int, default=LossConfig().cons_warmup_epochs,
                   help="occlusion_consistency: epochs over which the consistency weight ramps to full (E_w, Eq. 5)")
    p.add_argument("--freeze-backbone-epochs", type=int, default=0, help="train only the heads for the first N epochs")
    p.add_argument("--init", "--init-from", dest="init_from", default=None, metavar="CHECKPOINT",
                   help="fine-tune: initialise from this checkpoint's weights (same classes; its architecture wins "
                        "over --config); recorded in the metadata; unset: random initialisation")
    p.add_argument("--precision", choices=("auto", "bf16", "fp32"), default="auto",
                   help="auto: bf16 autocast when the CPU has AMX/AVX512-BF16, else fp32")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default=d.device,
                   help="auto: the GPU when torch sees CUDA, else the CPU")
    p.add_argument("--threads", type=int, default=0,
                   help="torch CPU threads (0: automatic, 1 when other processes already fill the cores, else all "
                        "cores; 2 competing threads measured 8x slower than 1 on a loaded 2-core machine)")
    p.add_argument("--no-resume", action="store_true", help="start over even if --out holds a resume point")
    p.add_argument("--stop-after", type=int, default=None,
                   help="stop after N more epochs (resume later with the same command); unset: train to the end")
    p.add_argument("--no-progress", "--quiet", dest="quiet", action="store_true",
                   help="no progress bar (and no per-epoch lines)")
    return p


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    args = build_parser().parse_args(argv)
    try:
        parts = [WindowDataset.load(path) for path in args.data]
        dataset = parts[0] if len(parts) == 1 else WindowDataset.concat(parts)
        val = WindowDataset.load(args.val) if args.val else None
        if args.val_subjects:
            held = [s.strip() for s in args.val_subjects.split(",") if s.strip()]
            unknown = sorted(set(held) - set(dataset.subject.tolist()))
            if unknown:
                raise TrainConfigError(f"--val-subjects: {unknown} not among the subjects of {' '.join(args.data)}")
            mask = np.isin(dataset.subject, held)
            val = dataset.subset(mask) if val is None else WindowDataset.concat([val, dataset.subset(mask)])
            dataset = dataset.subset(~mask)
        model_cfg = ModelConfig.paper() if args.config == "paper" else ModelConfig.small()
        config = TrainConfig(mode=args.mode, epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                             momentum=args.momentum, weight_decay=args.weight_decay, warmup_epochs=args.warmup_epochs,
                             seed=args.seed, freeze_backbone_epochs=args.freeze_backbone_epochs,
                             precision=args.precision, device=args.device, threads=args.threads,
                             classes=_parse_classes(",".join(args.classes), dataset), model=model_cfg,
                             loss=LossConfig(cons_warmup_epochs=args.cons_warmup_epochs),
                             occlusion=_occlusion_config(args.occlusion_modes))
        path = train(dataset, config, args.out, val=val, init_from=args.init_from, resume=not args.no_resume,
                     progress=not args.quiet,
                     extra_metadata={"dataset_path": " ".join(args.data),
                                     "command": " ".join(shlex.quote(a) for a in
                                                         ["python", "-m", "sg.recognition.train",
                                                          *(argv if argv is not None else sys.argv[1:])])},
                     stop_after=args.stop_after)
    except (WindowDatasetError, TrainConfigError, CheckpointError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    meta = read_metadata(path)
    last = meta["history"][-1] if meta.get("history") else {}
    cal = meta.get("calibration", {})
    print(json.dumps({"checkpoint": str(path), "classes": meta["classes"], "epochs_done": meta["epochs_done"],
                      "epochs": config.epochs,
                      "final_train_acc": last.get("train_acc"), "val_acc": meta.get("val_acc"),
                      "temperature": meta.get("temperature"), "ece_before": cal.get("ece_before"),
                      "ece_after": cal.get("ece_after"),
                      "weights_sha256": meta["weights_sha256"][:12]}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
