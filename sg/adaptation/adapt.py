"""Offline adaptation (paper §3.3, §4.3): expand K -> K_new, rehearsal fine-tune, validation gate.

``python -m sg.adaptation.adapt --base BASE.safetensors --rehearsal LAB.npz --pseudo PSEUDO.npz
--validation HELDOUT.npz --out NEW.safetensors`` expands the base classifier to the new
vocabulary (old rows of the fused, body and hand heads copied, new rows initialised),
fine-tunes it on the original human-labelled windows (rehearsal) plus the verified
pseudo-labelled windows (lr 0.005, 50 epochs, backbone frozen for the first 5), evaluates
base and candidate clip by clip on the held-out set, and writes the new checkpoint only when
the gate passes: original-class accuracy drops by at most 1 point and the new classes improve.
The gate's figures go into the checkpoint metadata (and, passed or not, into ``--report``).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from sg.core.cli import NameList
from sg.core.types import ORIGINAL_CLASSES
from sg.recognition.checkpoint import CheckpointError, load_model, save_checkpoint
from sg.recognition.model import DualStreamGCN
from sg.recognition.recognizer import Recognizer
from sg.recognition.windows import WindowDataset, WindowDatasetError


class AdaptationError(ValueError):
    """Inputs that cannot be adapted together (vocabularies, layouts, empty sets); names the input and field."""


@dataclass(frozen=True)
class AdaptConfig:
    """Fine-tuning and gate settings; defaults are the paper's (Table 7) and docs/protocols.md, P4."""

    lr: float = 0.005
    epochs: int = 50
    freeze_backbone_epochs: int = 5
    batch_size: int = 64
    seed: int = 42
    max_original_drop: float = 0.01     # the gate: original-class clip accuracy may drop by at most 1 point
    min_new_gain: float = 0.0           # ... and new-class clip accuracy must rise by more than this
    rehearsal_clips_per_class: int | None = None  # rehearsal memory: None = every original window (the paper)
    eval_batch: int = 256
    threads: int = 0                    # torch threads while fine-tuning; 0 = sg.recognition.train's choice by load

    def __post_init__(self) -> None:
        if not self.lr > 0:
            raise ValueError(f"AdaptConfig.lr must be > 0, got {self.lr}")
        if self.epochs < 1 or not 0 <= self.freeze_backbone_epochs <= self.epochs:
            raise ValueError(f"AdaptConfig: need epochs >= 1 and 0 <= freeze_backbone_epochs <= epochs, got "
                             f"{self.epochs} and {self.freeze_backbone_epochs}")
        if self.batch_size < 1 or self.eval_batch < 1:
            raise ValueError(f"AdaptConfig: batch sizes must be >= 1, got {self.batch_size}, {self.eval_batch}")
        if self.max_original_drop < 0:
            raise ValueError(f"AdaptConfig.max_original_drop must be >= 0, got {self.max_original_drop}")
        if self.threads < 0:
            raise ValueError(f"AdaptConfig.threads must be >= 0, got {self.threads}")
        if self.rehearsal_clips_per_class is not None and self.rehearsal_clips_per_class < 1:
            raise ValueError(f"AdaptConfig.rehearsal_clips_per_class must be >= 1, got {self.rehearsal_clips_per_class}")


# --- classifier expansion -------------------------------------------------------------------


def expand_classifier(model: DualStreamGCN, old_classes: Sequence[str], new_classes: Sequence[str],
                      seed: int = 0) -> DualStreamGCN:
    """A K_new-class copy of ``model``: every old class keeps its head rows (by name), new rows are freshly initialised.

    Backbones, projections and attention are copied unchanged, so for the same input the old
    classes' logits of all three heads are exactly those of ``model``.
    """
    old, new = tuple(old_classes), tuple(new_classes)
    if len(old) != model.num_classes:
        raise AdaptationError(f"expand_classifier: {len(old)} old class names for a {model.num_classes}-class model")
    missing = [c for c in old if c not in new]
    if missing:
        raise AdaptationError(f"expand_classifier: new vocabulary lacks old class(es) {missing}; adaptation only adds classes")
    if len(set(new)) != len(new):
        raise AdaptationError(f"expand_classifier: new vocabulary has duplicates: {list(new)}")
    torch.manual_seed(seed)  # the new rows' initialisation is the model's own head initialisation, seeded
    out = DualStreamGCN(model.config, len(new))
    head_names = {"fused_head", "body_head", "hand_head"}
    body = {k: v for k, v in model.state_dict().items() if k.split(".")[0] not in head_names}
    missing_keys, unexpected = out.load_state_dict(body, strict=False)
    if unexpected or any(k.split(".")[0] not in head_names for k in missing_keys):
        raise AdaptationError(f"expand_classifier: model layout mismatch (missing {missing_keys}, unexpected {unexpected})")
    rows = torch.tensor([new.index(c) for c in old])
    with torch.no_grad():
        for name in sorted(head_names):
            src, dst = getattr(model, name), getattr(out, name)
            dst.weight[rows] = src.weight
            dst.bias[rows] = src.bias
    return out.train(model.training)


def remap_labels(data: WindowDataset, classes: Sequence[str], source: str = "dataset") -> WindowDataset:
    """The same windows with labels re-indexed into ``classes`` (every class present must exist there)."""
    classes = tuple(classes)
    if data.classes == classes:
        return data
    present = sorted(set(data.label.tolist()))
    unknown = [data.classes[i] for i in present if data.classes[i] not in classes]
    if unknown:
        raise AdaptationError(f"{source}: field label uses class(es) {unknown} that are not in {list(classes)}")
    lut = np.array([classes.index(c) if c in classes else -1 for c in data.classes], np.int64)
    return WindowDataset(data.body, data.hands, data.face, lut[data.label], data.subject, data.clip, classes,
                         data.image_size, dict(data.meta))


# --- clip-level evaluation ------------------------------------------------------------------


def window_probabilities(model: DualStreamGCN, classes: Sequence[str], data: WindowDataset,
                         target_classes: Sequence[str], batch: int = 256) -> np.ndarray:
    """Fused softmax of every window, placed in the ``target_classes`` space (classes the model lacks get 0)."""
    rec = Recognizer(model.eval(), classes)
    cols = [tuple(target_classes).index(c) for c in classes if c in target_classes]
    keep = [i for i, c in enumerate(classes) if c in target_classes]
    out = np.zeros((len(data), len(target_classes)), np.float32)
    for s in range(0, len(data), batch):
        fused, _, _ = rec.predict_arrays(data.body[s:s + batch], data.hands[s:s + batch], data.face[s:s + batch])
        out[s:s + batch][:, cols] = fused[:, keep]
    return out


def clip_predictions(probs: np.ndarray, clip: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per clip: the most frequent top-1 class of its windows, ties broken by mean probability.

    Returns (clip ids in first-seen order, predicted class index per clip).
    """
    ids, first, inverse = np.unique(clip, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    k = probs.shape[1]
    votes = np.zeros((len(ids), k))
    np.add.at(votes, (inverse, probs.argmax(1)), 1.0)
    mean_p = np.zeros((len(ids), k))
    np.add.at(mean_p, inverse, probs)
    mean_p /= np.bincount(inverse, minlength=len(ids))[:, None]
    pred = np.argmax(votes + 1e-3 * mean_p, axis=1)  # a vote outweighs any probability difference (< 1e-3)
    return ids[order], pred[order]


@dataclass(frozen=True)
class ClipMetrics:
    """Paper Table 4 quantities on one test set (fractions in [0, 1]; nan when a group has no clips)."""

    clips: int
    accuracy: float            # overall clip accuracy in the expanded label space
    macro_f1: float            # clip macro F1 over the classes present in the test set
    original_accuracy: float   # clips whose true class is an original class
    new_accuracy: float        # clips whose true class was added by adaptation
    per_class: dict[str, float] = field(default_factory=dict)  # clip accuracy (recall) per class


def clip_metrics(probs: np.ndarray, data: WindowDataset, original: Sequence[str] = ORIGINAL_CLASSES) -> ClipMetrics:
    """Clip-level accuracy, macro F1 and original/new accuracies of window probabilities on ``data``."""
    if len(data) == 0:
        raise AdaptationError("clip_metrics: the test set is empty")
    ids, pred = clip_predictions(probs, data.clip)
    first = {c: i for i, c in reversed(list(enumerate(data.clip.tolist())))}
    truth = np.array([data.label[first[c]] for c in ids.tolist()])
    classes = data.classes
    correct = pred == truth
    is_orig = np.array([classes[t] in original for t in truth])
    f1s, per_class = [], {}
    for k in sorted(set(truth.tolist())):
        tp = np.sum((pred == k) & (truth == k))
        fp = np.sum((pred == k) & (truth != k))
        fn = np.sum((pred != k) & (truth == k))
        f1s.append(2 * tp / (2 * tp + fp + fn) if tp + fp + fn else 0.0)
        per_class[classes[k]] = float(tp / (tp + fn))
    mean = lambda m: float(correct[m].mean()) if m.any() else float("nan")  # noqa: E731
    return ClipMetrics(len(ids), float(correct.mean()), float(np.mean(f1s)), mean(is_orig), mean(~is_orig), per_class)


# --- the validation gate ----------------------------------------------------------------------


@dataclass(frozen=True)
class GateResult:
    """Whether a candidate may replace the base model, and the figures the decision rests on."""

    passed: bool
    reasons: tuple[str, ...]
    base: ClipMetrics
    candidate: ClipMetrics
    max_original_drop: float
    min_new_gain: float

    def to_dict(self) -> dict:
        """JSON-ready figures (recorded in the checkpoint metadata)."""
        return {"passed": self.passed, "reasons": list(self.reasons), "base": asdict(self.base),
                "candidate": asdict(self.candidate), "max_original_drop": self.max_original_drop,
                "min_new_gain": self.min_new_gain}


def gate(base: ClipMetrics, candidate: ClipMetrics, max_original_drop: float = 0.01,
         min_new_gain: float = 0.0) -> GateResult:
    """Pass only if original-class accuracy drops by at most ``max_original_drop`` and new classes improve."""
    reasons = []
    drop = base.original_accuracy - candidate.original_accuracy
    if not np.isfinite(candidate.original_accuracy):
        reasons.append("the validation set has no original-class clips")
    elif drop > max_original_drop + 1e-9:
        reasons.append(f"original-class accuracy dropped {100 * drop:.1f} points "
                       f"({100 * base.original_accuracy:.1f} -> {100 * candidate.original_accuracy:.1f}; "
                       f"at most {100 * max_original_drop:.1f} allowed)")
    base_new = base.new_accuracy if np.isfinite(base.new_accuracy) else 0.0
    if not np.isfinite(candidate.new_accuracy):
        reasons.append("the validation set has no new-class clips")
    elif not candidate.new_accuracy - base_new > min_new_gain:
        reasons.append(f"new-class accuracy did not improve ({100 * base_new:.1f} -> {100 * candidate.new_accuracy:.1f})")
    return GateResult(not reasons, tuple(reasons), base, candidate, max_original_drop, min_new_gain)


# --- fine-tuning (sg.recognition.train's loop, losses and occlusion augmentation) ----------------------------


def fine_tune(model: DualStreamGCN, classes: Sequence[str], data: WindowDataset, base_meta: dict,
              config: AdaptConfig, work_dir: str | Path, *, val: WindowDataset | None = None,
              resume: bool = True, progress: bool = True) -> tuple[DualStreamGCN, dict]:
    """Fine-tune an expanded model with ``sg.recognition.train.train``: same training mode, features and losses as the base.

    lr ``config.lr`` on a per-iteration cosine without warm-up (the frozen-backbone epochs play
    that role), ``config.epochs`` epochs, the backbone frozen for ``freeze_backbone_epochs``.
    ``work_dir`` holds sg.recognition.train's history and resume point, so an interrupted run continues.
    """
    from sg.recognition.features import FeatureConfig
    from sg.recognition.train import TrainConfig, train

    base_train = base_meta.get("train_config") or {}
    tc = TrainConfig(
        mode=str(base_train.get("mode", "occlusion_aug")),  # the paper adapts the occlusion-augmentation model
        epochs=config.epochs, batch_size=config.batch_size, lr=config.lr, warmup_epochs=0, seed=config.seed,
        freeze_backbone_epochs=config.freeze_backbone_epochs, model=model.config, threads=config.threads,
        features=FeatureConfig(**base_meta.get("feature_config", {})),
    )
    if data.classes != tuple(classes):
        raise AdaptationError(f"fine_tune: training set classes {list(data.classes)} are not {list(classes)}")
    path = train(data, tc, work_dir, val=val, init_model=model, resume=resume, progress=progress)
    tuned, meta = load_model(path)
    return tuned, meta


# --- the whole step -----------------------------------------------------------------------------


@dataclass(frozen=True)
class AdaptResult:
    """Outcome of one adaptation: the gate, and the checkpoint written (None when the gate refused)."""

    gate: GateResult
    checkpoint: Path | None
    classes: tuple[str, ...]
    train_windows: int
    pseudo_windows: int
    validation_windows: int
    validation_rule: str = ""        # where the gate's validation clips came from


def split_by_clip(data: WindowDataset, fraction: float, seed: int) -> tuple[WindowDataset, WindowDataset]:
    """(train, held-out): whole clips, about ``fraction`` of each class's clips held out (at least one when a class has two)."""
    rng = np.random.default_rng(seed)
    held: set[str] = set()
    for k in sorted(set(data.label.tolist())):
        clips = sorted(set(data.clip[data.label == k].tolist()))
        n = int(round(fraction * len(clips)))
        if len(clips) >= 2:
            n = min(max(n, 1), len(clips) - 1)
        else:
            n = 0
        held.update(rng.permutation(clips)[:n].tolist())
    mask = np.isin(data.clip, sorted(held))
    return data.subset(~mask), data.subset(mask)


def hold_out_unseen_subjects(rehearsal: WindowDataset, base_meta: dict, fraction: float, seed: int
                             ) -> tuple[WindowDataset, WindowDataset, str]:
    """(rehearsal, original-class validation, the rule used): the base model's validation subjects when it names some.

    A validation clip of a subject the base model trained on scores about 100% for the base, so any
    candidate looks like forgetting; clips of its held-out subjects (checkpoint field ``val_subjects``)
    measure the original classes as deployment meets them. Without such subjects in ``rehearsal``,
    ``fraction`` of each class's clips are held out instead.
    """
    unseen = sorted(set(base_meta.get("val_subjects") or ()) & set(rehearsal.subject.tolist()))
    if unseen:
        mask = np.isin(rehearsal.subject, unseen)
        if mask.all():
            raise AdaptationError(f"rehearsal: every window belongs to the base model's validation subjects {unseen}; "
                                  "nothing is left to rehearse on")
        return (rehearsal.subset(~mask), rehearsal.subset(mask),
                f"original classes: subjects {', '.join(unseen)}, which the base model never trained on")
    train, held = split_by_clip(rehearsal, fraction, seed)
    return train, held, f"original classes: {fraction:.0%} of the rehearsal clips (the base names no unseen subject)"


def rehearsal_memory(data: WindowDataset, clips_per_class: int, seed: int) -> WindowDataset:
    """A class-balanced rehearsal memory: the windows of at most ``clips_per_class`` whole clips of each class, seeded."""
    rng = np.random.default_rng(seed)
    keep: list[str] = []
    for k in sorted(set(data.label.tolist())):
        clips = sorted(set(data.clip[data.label == k].tolist()))
        keep.extend(rng.permutation(clips)[:clips_per_class].tolist())
    return data.subset(np.isin(data.clip, sorted(keep)))


def _load_windows(path: str | Path, what: str) -> WindowDataset:
    try:
        return WindowDataset.load(path)
    except WindowDatasetError as e:
        raise AdaptationError(f"--{what}: {e}") from None


def adapt(
    base_checkpoint: str | Path,
    rehearsal: WindowDataset,
    pseudo: WindowDataset,
    out: str | Path,
    *,
    validation: WindowDataset | None = None,
    classes: Sequence[str] | None = None,
    config: AdaptConfig = AdaptConfig(),
    val_fraction: float = 0.2,
    command: str = "",
    work_dir: str | Path | None = None,
    resume: bool = True,
    progress: bool = True,
) -> AdaptResult:
    """Expand, fine-tune with rehearsal, gate on held-out data; write ``out`` only when the gate passes."""
    try:
        base, base_meta = load_model(base_checkpoint)
    except CheckpointError as e:
        raise AdaptationError(f"--base: {e}") from None
    old = tuple(base_meta["classes"])
    vocab = tuple(classes) if classes is not None else tuple(dict.fromkeys(old + tuple(pseudo.classes)))
    if vocab == old:
        raise AdaptationError(f"nothing to add: the vocabulary {list(vocab)} is the base model's")
    rehearsal = remap_labels(rehearsal, vocab, "rehearsal")
    pseudo = remap_labels(pseudo, vocab, "pseudo")
    for name, d in (("rehearsal", rehearsal), ("pseudo", pseudo)):
        if len(d) == 0:
            raise AdaptationError(f"{name}: the dataset is empty")
        if d.window != int(base_meta.get("window", 16)):
            raise AdaptationError(f"{name}: field body has {d.window}-frame windows, the base model uses {base_meta.get('window', 16)}")
    added = [c for c in vocab if c not in old]
    leaked = sorted({vocab[k] for k in set(rehearsal.label.tolist())} - set(old))
    if leaked:  # human labels of the new classes would make the pseudo-labels pointless and the test optimistic
        raise AdaptationError(f"rehearsal: field label holds windows of {leaked}, which the base model was not trained on; "
                              f"rehearsal is the base model's original classes {list(old)} only")
    if not set(added) & {vocab[k] for k in set(pseudo.label.tolist())}:
        raise AdaptationError(f"pseudo: field label holds no window of the added classes {added}; "
                              "there is nothing to learn them from (mine and verify more deployment clips)")
    if validation is None:
        rehearsal, val_old, validation_rule = hold_out_unseen_subjects(rehearsal, base_meta, val_fraction, config.seed)
        pseudo, val_new = split_by_clip(pseudo, val_fraction, config.seed + 1)
        validation = WindowDataset.concat([val_old, val_new])
        validation_rule += f"; new classes: {val_fraction:.0%} of the pseudo-labelled clips"
    else:
        validation = remap_labels(validation, vocab, "validation")
        validation_rule = "given (--validation)"
    if config.rehearsal_clips_per_class is not None:  # drawn after the gate's hold-out, which stays whole
        rehearsal = rehearsal_memory(rehearsal, config.rehearsal_clips_per_class, config.seed)
    train_set = WindowDataset.concat([rehearsal, pseudo])

    candidate = expand_classifier(base, old, vocab, seed=config.seed)
    work = Path(work_dir) if work_dir is not None else Path(out).with_name(Path(out).stem + ".work")
    candidate, train_meta = fine_tune(candidate, vocab, train_set, base_meta, config, work, val=validation,
                                      resume=resume, progress=progress)

    base_m = clip_metrics(window_probabilities(base, old, validation, vocab, config.eval_batch), validation, old)
    cand_m = clip_metrics(window_probabilities(candidate, vocab, validation, vocab, config.eval_batch), validation, old)
    result = gate(base_m, cand_m, config.max_original_drop, config.min_new_gain)
    written = None
    if result.passed:
        meta = dict(train_meta)
        meta.update(
            classes=list(vocab),
            adaptation={
                "gate": result.to_dict(),
                "base_checkpoint": str(base_checkpoint),
                "base_weights_sha256": base_meta["weights_sha256"],
                "base_classes": list(old),
                "added_classes": added,
                "config": asdict(config),
                "rehearsal_sha256": rehearsal.sha256(), "rehearsal_windows": len(rehearsal),
                "pseudo_sha256": pseudo.sha256(), "pseudo_windows": len(pseudo),
                "validation_sha256": validation.sha256(), "validation_windows": len(validation),
                "validation_rule": validation_rule,
                "command": command,
                "base_command": base_meta.get("command", ""),
            },
        )
        save_checkpoint(out, candidate, meta)
        written = Path(out)
    return AdaptResult(result, written, vocab, len(train_set), len(pseudo), len(validation), validation_rule)


def format_gate(result: GateResult) -> str:
    """A small Markdown table of the gate's figures."""
    b, c = result.base, result.candidate
    pct = lambda x: "-" if not np.isfinite(x) else f"{100 * x:.1f}"  # noqa: E731
    rows = [("clip accuracy, all classes", b.accuracy, c.accuracy), ("clip macro F1", b.macro_f1, c.macro_f1),
            ("original-class clip accuracy", b.original_accuracy, c.original_accuracy),
            ("new-class clip accuracy", b.new_accuracy, c.new_accuracy)]
    lines = ["| validation (held out) | base | candidate |", "|---|---|---|"]
    lines += [f"| {name} | {pct(x)} | {pct(y)} |" for name, x, y in rows]
    verdict = "PASSED" if result.passed else "REFUSED: " + "; ".join(result.reasons)
    return "\n".join(lines) + f"\n\ngate ({b.clips} clips): {verdict}"


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Every option's default in its help; the description keeps its own line breaks."""


def build_parser() -> argparse.ArgumentParser:
    """The ``python -m sg.adaptation.adapt`` command line."""
    d = AdaptConfig()
    p = argparse.ArgumentParser(prog="python -m sg.adaptation.adapt", formatter_class=_HelpFormatter,
                                description=__doc__ + "\nThe protocol around it: docs/protocols.md, P4.\n")
    p.add_argument("--base", required=True, default=argparse.SUPPRESS,
                   help="checkpoint of the deployed model (e.g. the 7-class one)")
    p.add_argument("--rehearsal", required=True, default=argparse.SUPPRESS,
                   help="sg-windows/1 file of the original human-labelled windows")
    p.add_argument("--pseudo", required=True, default=argparse.SUPPRESS,
                   help="sg-windows/1 file of verified pseudo-labelled windows (python -m sg.adaptation.segments export)")
    p.add_argument("--out", required=True, default=argparse.SUPPRESS,
                   help="where to write the adapted checkpoint (only if the gate passes)")
    p.add_argument("--validation", default=None,
                   help="held-out sg-windows/1 file for the gate; unset: hold out --val-fraction of the clips of "
                        "both training sets")
    p.add_argument("--val-fraction", type=float, default=0.2, help="clips held out per class when --validation is absent")
    p.add_argument("--classes", nargs="+", action=NameList, default=None, metavar="NAME",
                   help="the expanded vocabulary in output order, space- or comma-separated, or a count N for the "
                        "first N of the vocabulary; unset: the base classes, then the pseudo set's others")
    p.add_argument("--lr", type=float, default=d.lr, help=f"fine-tuning learning rate (paper: {d.lr})")
    p.add_argument("--epochs", type=int, default=d.epochs, help=f"fine-tuning epochs (paper: {d.epochs})")
    p.add_argument("--freeze-epochs", type=int, default=d.freeze_backbone_epochs,
                   help=f"epochs with the backbone frozen, heads only (paper: {d.freeze_backbone_epochs})")
    p.add_argument("--batch-size", type=int, default=d.batch_size, help=f"minibatch size (paper: {d.batch_size})")
    p.add_argument("--seed", type=int, default=d.seed, help=f"seed of initialisation, shuffling and the split (paper: {d.seed})")
    p.add_argument("--rehearsal-clips", type=int, default=None, metavar="N",
                   help="rehearse on at most N clips per original class (a balanced memory, seeded); unset: all")
    p.add_argument("--max-original-drop", type=float, default=100 * d.max_original_drop,
                   help="gate: largest allowed drop of original-class clip accuracy, in points")
    p.add_argument("--min-new-gain", type=float, default=100 * d.min_new_gain,
                   help="gate: new-class clip accuracy must rise by more than this many points")
    p.add_argument("--work-dir", default=None,
                   help="sg.recognition.train's folder (history, resume point); unset: <out without suffix>.work next "
                        "to --out")
    p.add_argument("--no-resume", action="store_true", help="start fine-tuning afresh even if --work-dir has a resume point")
    p.add_argument("--report", default=None, help="also write the gate's figures as JSON here, passed or not; unset: none")
    p.add_argument("--threads", type=int, default=0,
                   help="torch CPU threads (0: automatic, 1 when other processes already fill the cores, else all "
                        "cores)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: 0 when the new checkpoint was written, 1 when the gate refused it, 2 on bad input."""
    args = build_parser().parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.classes and len(args.classes) == 1 and args.classes[0].isdigit():
        from sg.core.types import ALL_CLASSES

        args.classes = list(ALL_CLASSES[:int(args.classes[0])])
    try:
        config = AdaptConfig(lr=args.lr, epochs=args.epochs, freeze_backbone_epochs=args.freeze_epochs,
                             batch_size=args.batch_size, seed=args.seed, max_original_drop=args.max_original_drop / 100,
                             min_new_gain=args.min_new_gain / 100, rehearsal_clips_per_class=args.rehearsal_clips,
                             threads=args.threads or 0)
        if not 0 < args.val_fraction < 1:
            raise AdaptationError(f"--val-fraction must be in (0, 1), got {args.val_fraction}")
        rehearsal = _load_windows(args.rehearsal, "rehearsal")
        pseudo = _load_windows(args.pseudo, "pseudo")
        validation = _load_windows(args.validation, "validation") if args.validation else None
        command = "python -m sg.adaptation.adapt " + " ".join(sys.argv[1:] if argv is None else argv)
        result = adapt(args.base, rehearsal, pseudo, args.out, validation=validation, classes=args.classes,
                       config=config, val_fraction=args.val_fraction, command=command, work_dir=args.work_dir,
                       resume=not args.no_resume, progress=not args.no_progress)
    except (AdaptationError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_gate(result.gate))
    if args.report:
        from sg.core.io import atomic_write_bytes

        report = {"gate": result.gate.to_dict(), "checkpoint": str(result.checkpoint) if result.checkpoint else None,
                  "classes": list(result.classes), "train_windows": result.train_windows,
                  "pseudo_windows": result.pseudo_windows, "validation_windows": result.validation_windows}
        atomic_write_bytes(Path(args.report), json.dumps(report, indent=1).encode())
    if result.checkpoint is None:
        print(f"not written: {args.out} (the deployed model stays as it is)")
        return 1
    print(f"wrote {result.checkpoint}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
