"""``python -m scenarios.adaptation``: offline deployment adaptation (P4, paper Table 4) end to end in the world.

1. Deployment: every adapt-pool participant performs all 10 gestures (``--deploy-takes`` takes
   each) in front of the simulated G1 running the 7-class base model, with the SegmentMiner
   saving uncertain segments (u > 0.3) with their rendered RGB clips (the greeter loop, mining on).
2. Labelling: the oracle labeler splits each segment at the scripted ground-truth boundaries
   with boundary jitter and 5.6% wrong labels; clips under 3 s are dropped.
3. Verification: the automatic reviewer rejects labels that disagree with the ground truth
   (at ``--reviewer-accuracy``).
4. Adaptation: ``sg.adapt`` expands 7 -> 10, fine-tunes on the rehearsal windows plus the
   verified pseudo-labelled windows and gates the candidate on held-out clips.
5. Test: base and fine-tuned model on the held-out 10-class test set (other takes of the adapt
   pool), clip by clip, printed in the layout of Table 4 beside the paper's numbers.

Everything lands in one run folder ``<out>/adaptation-<UTC time>/``: the deployment trials and
segment store, the ground truth, the pseudo-labelled and test window sets, the adapted
checkpoint (when the gate passed), ``adaptation.json`` and ``adaptation.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

from scenarios.greeter import DEFAULT_CHECKPOINT, GreeterConfig, ProtocolError, build_specs, machine_description, run_protocol
from scenarios.trial import CheckpointMissing
from sg.adapt import AdaptConfig, AdaptationError, adapt, clip_metrics, format_gate, window_probabilities
from sg.checkpoint import load_model
from sg.labeling.base import MIN_CLIP_S, label_store
from sg.labeling.oracle import GroundTruth, OracleConfig, OracleLabeler
from sg.labeling.review import AutoReviewer
from sg.segments.dataset import verified_windows
from sg.segments.store import SegmentStore, SegmentStoreError, atomic_write_bytes
from sg.types import ALL_CLASSES, ORIGINAL_CLASSES
from sg.windows import WindowDataset

# Paper Table 4 (real robot, 5 held-out subjects) and §4.3 counts: reference only, never copied into a result.
PAPER_TABLE4 = {
    "accuracy": (64.6, 87.9), "macro_f1": (56.7, 88.5), "original_accuracy": (98.5, 98.5), "new_accuracy": (None, 67.6),
}
PAPER_COUNTS = {"clips_proposed": 271, "clips_kept": 71, "labels_rejected": 4, "pseudo_clips": 67}


@dataclass(frozen=True)
class AdaptationProtocolConfig:
    """Everything that defines one P4 run (the CLI flags, resolved)."""

    base: str
    rehearsal: str
    participants: int = 5
    deploy_takes: int = 2
    test_takes: int = 2
    sensing: str = "rendered"
    seed: int = 0
    workers: int = 1
    wrong_label_rate: float = 0.056
    jitter_s: float = 0.3
    reviewer_accuracy: float = 1.0
    min_clip_s: float = MIN_CLIP_S
    epochs: int = 50
    lr: float = 0.005
    freeze_epochs: int = 5
    batch_size: int = 64
    out: str = "runs"
    install: str | None = None

    def __post_init__(self):
        for name in ("participants", "deploy_takes", "test_takes", "workers", "epochs", "batch_size"):
            if getattr(self, name) < 1:
                raise ProtocolError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if self.sensing not in ("rendered", "ground-truth"):
            raise ProtocolError(f"--sensing must be 'rendered' or 'ground-truth', got {self.sensing!r}")
        if not Path(self.rehearsal).is_file():
            raise ProtocolError(f"--rehearsal {self.rehearsal}: file not found")


def ground_truth_of(specs) -> GroundTruth:
    """Scripted timelines of the deployment trials: idle lead-in, the gesture (onset to end of retraction), idle tail."""
    timelines = {}
    for spec in specs:
        rec = spec.recording
        seg = rec.meta.get("segments", {})
        if "onset" in seg and "retraction" in seg:
            a, b = float(seg["onset"][0]), min(float(seg["retraction"][1]), float(rec.duration))
        else:
            a, b = 0.0, float(rec.duration)
        intervals = [(a, b, spec.gesture)]
        if a > 0:
            intervals.insert(0, (0.0, a, "idle"))
        if rec.duration > b:
            intervals.append((b, float(rec.duration), "idle"))
        timelines[f"trial-{spec.index:04d}"] = intervals
    return GroundTruth(timelines)


def build_test_set(config: AdaptationProtocolConfig) -> WindowDataset:
    """Held-out 10-class windows: the adapt pool's takes after the deployment takes."""
    from sim.dataset import DatasetConfig, build, make_tasks

    tasks = make_tasks("adapt", ALL_CLASSES, config.deploy_takes + config.test_takes, config.seed + 1,
                       config.participants)
    tasks = [t for t in tasks if t.take >= config.deploy_takes]
    return build(tasks, ALL_CLASSES, DatasetConfig(sensing=config.sensing), workers=config.workers,
                 meta={"pool": "adapt", "role": "P4 held-out test", "takes_from": config.deploy_takes})


def _pct(x) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{100 * x:.1f}"


def format_table4(results: dict) -> str:
    """The paper's Table 4 layout, ours beside the paper's, plus the mining and labelling counts."""
    rows = [("Overall 10-class clip accuracy", "accuracy"), ("Clip macro F1", "macro_f1"),
            ("Original 7-class clip accuracy", "original_accuracy"), ("New 3-class clip accuracy", "new_accuracy")]
    base, tuned = results["test"]["base"], results["test"].get("fine_tuned")
    lines = ["| Metric | Base | Fine-tuned | Δ | paper: Base | Fine-tuned | Δ |", "|---|---|---|---|---|---|---|"]
    for name, key in rows:
        b = None if key == "new_accuracy" else base[key]  # the base model cannot predict new classes
        f = tuned[key] if tuned else None
        d = (f - b) if (b is not None and f is not None and math.isfinite(b) and math.isfinite(f)) else None
        pb, pf = PAPER_TABLE4[key]
        pd = f"{pf - pb:+.1f}" if pb is not None else "-"
        lines.append(f"| {name} | {_pct(b)} | {_pct(f)} | {'-' if d is None else f'{100 * d:+.1f}'} | "
                     f"{'-' if pb is None else pb} | {pf} | {pd} |")
    c = results["counts"]
    lines += [
        "",
        f"test set: {base['clips']} clips of the adapt pool (takes not used in deployment), clip = majority vote of its windows",
        f"mining: {c['trials']} deployment trials -> {c['segments']} uncertain segments (u > 0.3)",
        f"labelling: {c['clips_proposed']} single-action clips proposed, {c['clips_kept']} kept after the "
        f"{results['config']['min_clip_s']:g} s rule (paper: {PAPER_COUNTS['clips_proposed']} -> {PAPER_COUNTS['clips_kept']})",
        f"verification: {c['labels_rejected']} labels rejected, {c['pseudo_clips']} clips used "
        f"({c['pseudo_windows']} windows) (paper: {PAPER_COUNTS['labels_rejected']} rejected, {PAPER_COUNTS['pseudo_clips']} used)",
        f"gate: {'passed' if results['gate']['passed'] else 'REFUSED: ' + '; '.join(results['gate']['reasons'])}",
    ]
    return "\n".join(lines)


def run(config: AdaptationProtocolConfig, progress: bool = True) -> tuple[Path, dict]:
    """The whole protocol; returns (run folder, results)."""
    t_start = time.perf_counter()
    greeter = GreeterConfig(participants=config.participants, trials=config.deploy_takes, pool="adapt",
                            seed=config.seed, workers=config.workers, sensing=config.sensing,
                            checkpoint=config.base, out=config.out, mine=True)
    run_folder, _, records = run_protocol(greeter, progress=progress, title="P4 deployment sessions (7-class base model)",
                                          scenario="adaptation")
    folder = run_folder.path
    t_deploy = time.perf_counter() - t_start

    gt = ground_truth_of(build_specs(greeter))
    gt.save(folder / "ground_truth.json")
    store = SegmentStore(folder / "segments")
    n_segments = len(store.records())
    labeler = OracleLabeler(gt, OracleConfig(wrong_label_rate=config.wrong_label_rate,
                                             boundary_jitter_s=config.jitter_s, seed=config.seed))
    lab = label_store(store, labeler, min_clip_s=config.min_clip_s)
    review = AutoReviewer(store, gt, accuracy=config.reviewer_accuracy, seed=config.seed).review()
    pseudo, export = verified_windows(store, ALL_CLASSES, min_clip_s=config.min_clip_s)
    pseudo.save(folder / "pseudo.npz")
    store.close()

    test = build_test_set(config)
    test.save(folder / "test.npz")
    rehearsal = WindowDataset.load(config.rehearsal)
    adapt_cfg = AdaptConfig(lr=config.lr, epochs=config.epochs, freeze_backbone_epochs=config.freeze_epochs,
                            batch_size=config.batch_size, seed=42 + config.seed)
    command = "python -m scenarios.adaptation " + " ".join(sys.argv[1:])
    t0 = time.perf_counter()
    result = adapt(config.base, rehearsal, pseudo, folder / "adapted.safetensors", config=adapt_cfg,
                   command=command, progress=progress)
    t_adapt = time.perf_counter() - t0

    base_model, base_meta = load_model(config.base)
    base_classes = tuple(base_meta["classes"])
    test_res = {"base": asdict(clip_metrics(window_probabilities(base_model, base_classes, test, ALL_CLASSES), test,
                                            ORIGINAL_CLASSES))}
    if result.checkpoint is not None:
        tuned, tuned_meta = load_model(result.checkpoint)
        test_res["fine_tuned"] = asdict(clip_metrics(window_probabilities(tuned, tuple(tuned_meta["classes"]), test,
                                                                          ALL_CLASSES), test, ORIGINAL_CLASSES))
    else:  # the gate refused the candidate: there is no fine-tuned checkpoint to test
        test_res["fine_tuned"] = None
    results = {
        "config": asdict(config),
        "machine": machine_description(),
        "counts": {"trials": len(records), "segments": n_segments, "clips_proposed": lab.clips, "clips_kept": lab.kept,
                   "labels_rejected": review.rejected, "labels_accepted": review.accepted,
                   "pseudo_clips": export.clips_used, "pseudo_windows": export.windows,
                   "test_windows": len(test)},
        "gate": result.gate.to_dict(),
        "gate_table": format_gate(result.gate),
        "test": test_res,
        "checkpoint": str(result.checkpoint) if result.checkpoint else None,
        "wall_time_s": {"deployment": round(t_deploy, 1), "adaptation": round(t_adapt, 1),
                        "total": round(time.perf_counter() - t_start, 1)},
        "command": command,
    }
    if result.checkpoint is not None and config.install:
        dest = Path(config.install)
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(f".{dest.name}.tmp")
        shutil.copyfile(result.checkpoint, tmp)
        tmp.replace(dest)
        results["installed"] = str(dest)
    atomic_write_bytes(folder / "adaptation.json", json.dumps(results, indent=1).encode())
    md = (f"# Offline deployment adaptation (P4, paper Table 4)\n\n{format_table4(results)}\n\n"
          f"## Gate (validation clips held out of the training sets)\n\n{results['gate_table']}\n\n"
          f"Wall time: {results['wall_time_s']} s on {results['machine']}.\n\nCommand: `{command}`\n")
    atomic_write_bytes(folder / "adaptation.md", md.encode())
    return folder, results


def build_parser() -> argparse.ArgumentParser:
    """The CLI of the adaptation protocol."""
    p = argparse.ArgumentParser(prog="python -m scenarios.adaptation", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--base", default="assets/models/base7.safetensors",
                   help="the deployed 7-class checkpoint (python -m sg.train on the lab pool's 7 classes)")
    p.add_argument("--rehearsal", required=True,
                   help="original human-labelled windows for rehearsal (python -m sim.dataset --pool lab --classes original)")
    p.add_argument("--participants", type=int, default=5, help="adapt-pool participants (the pool has 5)")
    p.add_argument("--deploy-takes", type=int, default=2, help="deployment takes per participant and gesture")
    p.add_argument("--test-takes", type=int, default=2, help="held-out test takes per participant and gesture")
    p.add_argument("--sensing", choices=("rendered", "ground-truth"), default="rendered",
                   help="keypoints from the rendered head camera, or exact projected keypoints")
    p.add_argument("--seed", type=int, default=0, help="seed of placements, noise, labelling errors and review")
    p.add_argument("--workers", type=int, default=1, help="worker processes for the deployment trials and the test set")
    p.add_argument("--wrong-label-rate", type=float, default=0.056, help="oracle labeler: wrong labels (paper: 5.6%%)")
    p.add_argument("--jitter", type=float, default=0.3, help="oracle labeler: std of clip-boundary jitter, seconds")
    p.add_argument("--reviewer-accuracy", type=float, default=1.0,
                   help="automatic reviewer: probability of judging a label correctly")
    p.add_argument("--min-clip-s", type=float, default=MIN_CLIP_S, help="drop pseudo-label clips shorter than this")
    p.add_argument("--epochs", type=int, default=50, help="fine-tuning epochs (paper: 50)")
    p.add_argument("--lr", type=float, default=0.005, help="fine-tuning learning rate (paper: 0.005)")
    p.add_argument("--freeze-epochs", type=int, default=5, help="epochs with the backbone frozen (paper: 5)")
    p.add_argument("--batch-size", type=int, default=64, help="fine-tuning minibatch (paper: 64)")
    p.add_argument("--out", default="runs", help="root of run folders (writes <out>/adaptation-<UTC time>/)")
    p.add_argument("--install", default=None, metavar="PATH",
                   help=f"copy the adapted checkpoint here when the gate passes (e.g. {DEFAULT_CHECKPOINT}, "
                        "the greeter's default); its metadata records the commands that produced it")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point."""
    args = build_parser().parse_args(argv)
    try:
        config = AdaptationProtocolConfig(
            base=args.base, rehearsal=args.rehearsal, participants=args.participants, deploy_takes=args.deploy_takes,
            test_takes=args.test_takes, sensing=args.sensing, seed=args.seed, workers=args.workers,
            wrong_label_rate=args.wrong_label_rate, jitter_s=args.jitter, reviewer_accuracy=args.reviewer_accuracy,
            min_clip_s=args.min_clip_s, epochs=args.epochs, lr=args.lr, freeze_epochs=args.freeze_epochs,
            batch_size=args.batch_size, out=args.out, install=args.install)
        folder, results = run(config, progress=not args.no_progress)
    except (ProtocolError, CheckpointMissing, AdaptationError, SegmentStoreError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_table4(results))
    print(f"\nwall time {results['wall_time_s']['total']} s; run folder: {folder}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
