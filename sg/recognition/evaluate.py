"""Recognition and occlusion-robustness evaluation (protocol P1; paper Tables 1 and 6).

``evaluate_model`` scores one model on one window set: clean accuracy, the three structured
occlusions (Hand, Arm, Temporal-Hand) and random masking R10-R40 and R60, each occlusion with
independent realizations (3 by default). ``loso`` runs leave-one-subject-out folds for several
training modes as independent jobs (local processes, or a Ray cluster when asked), and
reports clean accuracy as mean +- std over folds and each occlusion as mean +- std over the
realizations of the accuracy pooled over all held-out windows, exactly the layout of Table 1.

``python -m sg.recognition.evaluate --data windows.npz --checkpoint model.safetensors`` scores a model,
including its calibration (``calibration_summary``: expected calibration error, 15 equal-width
bins, with the checkpoint's temperature and without it, and the reliability diagram
``reliability.png``); ``python -m sg.recognition.evaluate --data windows.npz --loso`` runs P1. Both write
JSON and Markdown, and ``masking_curves.png`` (accuracy against the masking ratio per training mode,
``sg.recognition.plots``), embedded in the Markdown.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from multiprocessing import get_context
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from sg.core.cli import NameList, make_parser
from sg.recognition.checkpoint import CheckpointError, load_model, temperature_of
from sg.recognition.features import FeatureConfig, as_tensor, derive_channels, normalize
from sg.recognition.losses import TRAINING_MODES, LossConfig
from sg.recognition.model import DualStreamGCN, ModelConfig
from sg.recognition.occlusion import OcclusionConfig, corrupt
from sg.recognition.windows import WindowDataset, WindowDatasetError

# Column name -> (corruption mode, fixed random ratio or None); None mode = clean.
COLUMNS: dict[str, tuple[str | None, float | None]] = {
    "clean": (None, None),
    "hand": ("hand", None),
    "arm": ("arm", None),
    "temporal_hand": ("temporal_hand", None),
    "r10": ("random", 0.1),
    "r20": ("random", 0.2),
    "r30": ("random", 0.3),
    "r40": ("random", 0.4),
    "r60": ("random", 0.6),
    "lost_hand": ("lost_hand", None),      # not in the paper: one hand lost frame by frame, as estimators do
}
COLUMN_TITLES = {"clean": "Clean", "hand": "Hand", "arm": "Arm", "temporal_hand": "Temporal-Hand",
                 "r10": "R10", "r20": "R20", "r30": "R30", "r40": "R40", "r60": "R60",
                 "lost_hand": "Lost-Hand"}
MODE_TITLES = {"standard": "Standard", "occlusion_aug": "Occlusion Aug.", "occlusion_consistency": "Occlusion Consistency"}


def predict_dataset(model: DualStreamGCN, dataset: WindowDataset, *, column: str = "clean", seed: int = 0,
                    features: FeatureConfig = FeatureConfig(), occlusion: OcclusionConfig = OcclusionConfig(),
                    batch_size: int = 256) -> np.ndarray:
    """Fused top-1 predictions (N,) for a dataset, clean or under one occlusion column."""
    if column not in COLUMNS:
        raise ValueError(f"unknown evaluation column {column!r}; choose from {list(COLUMNS)}")
    mode, ratio = COLUMNS[column]
    layout = model.layout
    body, hands = normalize(as_tensor(dataset.body), as_tensor(dataset.hands), features)
    face = as_tensor(dataset.face)
    if mode is not None:
        gen = torch.Generator().manual_seed(int(seed))
        body, hands = corrupt(body, hands, layout, gen, occlusion, mode=mode, ratio=ratio)
    model.eval()
    preds = []
    with torch.inference_mode():
        for s in range(0, len(dataset), batch_size):
            sl = slice(s, s + batch_size)
            feats = derive_channels(body[sl], hands[sl], face[sl], layout, features)
            preds.append(model(*feats)[0].argmax(-1).numpy())
    return np.concatenate(preds) if preds else np.zeros((0,), np.int64)


def evaluate_counts(model: DualStreamGCN, dataset: WindowDataset, realizations: int = 3, seed: int = 0,
                    columns: Sequence[str] = tuple(COLUMNS), features: FeatureConfig = FeatureConfig(),
                    occlusion: OcclusionConfig = OcclusionConfig()) -> dict:
    """Correct-window counts: {"n": N, "clean": [c], "<occlusion>": [c_r for each realization]}."""
    out: dict = {"n": len(dataset)}
    for ci, col in enumerate(columns):
        reps = 1 if col == "clean" else realizations
        out[col] = []
        for r in range(reps):
            pred = predict_dataset(model, dataset, column=col, seed=seed + 1000 * r + 17 * ci,
                                   features=features, occlusion=occlusion)
            out[col].append(int((pred == dataset.label).sum()))
    return out


def _mean_std(values: Sequence[float]) -> dict:
    v = np.asarray(values, np.float64)
    return {"mean": float(v.mean()) if v.size else float("nan"), "std": float(v.std()) if v.size else float("nan"),
            "values": [float(x) for x in v]}


def evaluate_model(model: DualStreamGCN, dataset: WindowDataset, realizations: int = 3, seed: int = 0,
                   features: FeatureConfig = FeatureConfig()) -> dict:
    """Accuracy (0..1) per column; occlusion columns as mean/std over realizations."""
    counts = evaluate_counts(model, dataset, realizations, seed, features=features)
    n = max(1, counts["n"])
    return {col: _mean_std([c / n for c in counts[col]]) for col in COLUMNS} | {"n": counts["n"]}


ACT_THRESHOLD = 0.7   # the controller's behaviour threshold (paper Table 7): a prediction this confident is acted on


def per_class_summary(probs: np.ndarray, labels: np.ndarray, classes: Sequence[str],
                      threshold: float = ACT_THRESHOLD) -> dict:
    """Per true class: windows, top-1 accuracy, and the share of windows confidently wrong (a wrong class at
    confidence >= ``threshold``, which the robot would act on); plus the same over all windows."""
    top, conf = probs.argmax(1), probs.max(1)
    wrong = (top != labels) & (conf >= threshold)

    def row(mask: np.ndarray) -> dict:
        n = int(mask.sum())
        return {"windows": n, "accuracy": float((top[mask] == labels[mask]).mean()) if n else float("nan"),
                "confident_wrong": float(wrong[mask].mean()) if n else float("nan")}

    return {"threshold": threshold, "all": row(np.ones(len(labels), bool)),
            "per_class": {c: row(labels == k) for k, c in enumerate(classes) if np.any(labels == k)}}


def calibration_summary(model: DualStreamGCN, dataset: WindowDataset, temperature: float = 1.0,
                        features: FeatureConfig = FeatureConfig(), diagram: str | os.PathLike | None = None,
                        title: str = "") -> dict:
    """ECE (15 bins) of the fused head with ``temperature`` and at T = 1, mean confidence, the
    per-bin table, and the per-class accuracy and confidently-wrong share at that temperature;
    writes the reliability diagram to ``diagram`` when given."""
    from sg.recognition.calibration import nll, reliability, reliability_diagram, softmax
    from sg.recognition.calibration import dataset_logits

    fused, _, _ = dataset_logits(model, dataset, features)
    raw, cal = softmax(fused), softmax(fused, temperature)
    r_raw, r_cal = reliability(raw, dataset.label), reliability(cal, dataset.label)
    if diagram is not None:
        curves = [("T = 1", raw)] + ([(f"T = {temperature:.3f}", cal)] if temperature != 1.0 else [])
        reliability_diagram(diagram, dataset.label, curves, title=title)
    return {"temperature": float(temperature), "ece": r_cal.ece, "ece_uncalibrated": r_raw.ece,
            "nll": nll(fused, dataset.label, temperature), "nll_uncalibrated": nll(fused, dataset.label),
            "mean_confidence": float(cal.max(1).mean()) if len(cal) else float("nan"),
            "mean_confidence_uncalibrated": float(raw.max(1).mean()) if len(raw) else float("nan"),
            "reliability": r_cal.to_dict(), "reliability_uncalibrated": r_raw.to_dict(),
            "per_class": per_class_summary(cal, dataset.label, dataset.classes)}


def per_class_markdown(models: Sequence[dict]) -> str:
    """One row per class: windows, then accuracy and confidently-wrong share for each model."""
    classes = list(dict.fromkeys(c for m in models for c in m["calibration"]["per_class"]["per_class"]))
    head = "| class | windows | " + " | ".join(f"{m['row']}: accuracy | confidently wrong" for m in models) + " |"
    lines = [head, "|---|---|" + "---|---|" * len(models)]
    pct = lambda x: "-" if x != x else f"{100 * x:.1f}"  # noqa: E731  (NaN: the class has no window)
    for c in [*classes, "all"]:
        rows = [m["calibration"]["per_class"]["all"] if c == "all" else m["calibration"]["per_class"]["per_class"].get(c, {})
                for m in models]
        n = next((r["windows"] for r in rows if r), 0)
        lines.append(f"| {'**all**' if c == 'all' else c} | {n} | "
                     + " | ".join(f"{pct(r.get('accuracy', float('nan')))} | {pct(r.get('confident_wrong', float('nan')))}"
                                  for r in rows) + " |")
    threshold = models[0]["calibration"]["per_class"]["threshold"]
    return ("Per class (fused head at the checkpoint's temperature; percent; confidently wrong = a wrong class at "
            f"confidence >= {threshold}, which the robot would act on):\n\n" + "\n".join(lines))


def _fold_job(job: dict) -> dict:
    """One LOSO fold: train on all subjects but one, evaluate on it (runs in a worker process)."""
    from sg.recognition.train import TrainConfig, train

    torch.set_num_threads(job["threads"])
    data = WindowDataset.load(job["data"])
    held = data.subject == job["subject"]
    config: TrainConfig = job["config"]
    out = Path(job["out"])
    final = out / "model.safetensors"
    if not final.exists():
        train(data.subset(~held), config, out, progress=False, extra_metadata={"loso_held_out": job["subject"]})
    model, _ = load_model(final)
    counts = evaluate_counts(model, data.subset(held), job["realizations"], job["seed"], features=config.features)
    return {"mode": job["mode"], "subject": job["subject"], "counts": counts}


def _run_jobs(jobs: list[dict], workers: int, use_ray: bool, progress: bool) -> list[dict]:
    if use_ray:
        try:
            import ray
        except ImportError:
            raise RuntimeError("--ray needs Ray: pip install 'sociogesture-sim[ray]' (or pip install ray)") from None
        if not ray.is_initialized():
            ray.init(address=os.environ.get("RAY_ADDRESS"))
        remote = ray.remote(num_cpus=jobs[0]["threads"])(_fold_job)
        return ray.get([remote.remote(j) for j in jobs])
    if workers <= 1:
        before = torch.get_num_threads()
        try:
            return [_fold_job(j) for j in jobs]
        finally:
            torch.set_num_threads(before)
    results = []
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(_fold_job, j) for j in jobs]
        it = futures
        if progress:
            from tqdm import tqdm
            it = tqdm(futures, desc="LOSO folds", dynamic_ncols=True)
        for f in it:
            results.append(f.result())
    return results


def aggregate_loso(results: list[dict], modes: Sequence[str]) -> dict:
    """Table 1/6 numbers: clean mean/std over folds; occlusions mean/std over pooled realizations."""
    table: dict = {}
    for mode in modes:
        rows = [r for r in results if r["mode"] == mode]
        if not rows:
            continue
        n_total = sum(r["counts"]["n"] for r in rows)
        entry = {"folds": len(rows), "windows": n_total,
                 "clean": _mean_std([r["counts"]["clean"][0] / max(1, r["counts"]["n"]) for r in rows]),
                 "per_fold_clean": {r["subject"]: r["counts"]["clean"][0] / max(1, r["counts"]["n"]) for r in rows}}
        for col in COLUMNS:
            if col == "clean":
                continue
            reps = len(rows[0]["counts"][col])
            entry[col] = _mean_std([sum(r["counts"][col][k] for r in rows) / max(1, n_total) for k in range(reps)])
        table[mode] = entry
    return table


def markdown_table(table: dict) -> str:
    """Tables 1 and 6 layout, accuracies in percent as mean +- std."""
    cols = list(COLUMNS)
    lines = ["| Training | " + " | ".join(COLUMN_TITLES[c] for c in cols) + " |",
             "|---|" + "---|" * len(cols)]
    for mode, entry in table.items():
        cells = [f"{100 * entry[c]['mean']:.1f} ± {100 * entry[c]['std']:.1f}" for c in cols]
        lines.append(f"| {MODE_TITLES.get(mode, mode)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def loso(dataset: WindowDataset, config, out_dir: str | os.PathLike, *, modes: Sequence[str] = TRAINING_MODES,
         subjects: Sequence[str] | None = None, realizations: int = 3, seed: int = 0, workers: int | None = None,
         threads: int | None = None, use_ray: bool = False, progress: bool = True) -> dict:
    """Leave-one-subject-out P1 for each training mode; writes loso.json and loso.md in ``out_dir``.

    Jobs (mode x held-out subject) run in ``workers`` processes (default: one per CPU core) with
    ``threads`` torch threads each (default: cores / workers), or as Ray tasks with ``use_ray``.
    A fold whose model already exists in ``out_dir`` is evaluated without retraining.
    """
    from sg.recognition.train import select_classes

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dataset = select_classes(dataset, config.classes)
    config = replace(config, classes=None)
    all_subjects = sorted(set(dataset.subject.tolist()))
    subjects = list(subjects) if subjects else all_subjects
    unknown = sorted(set(subjects) - set(all_subjects))
    if unknown:
        raise ValueError(f"loso: subjects {unknown} not in the dataset (has {all_subjects})")
    if len(all_subjects) < 2:
        raise ValueError(f"loso: need at least 2 subjects, the dataset has {all_subjects}")
    data_path = out / "windows.npz"
    dataset.save(data_path)
    cpus = os.cpu_count() or 1
    n_jobs = len(subjects) * len(modes)
    workers = workers or min(n_jobs, cpus)
    threads = threads or max(1, cpus // max(1, workers))
    jobs = [{"mode": m, "subject": s, "data": str(data_path), "config": replace(config, mode=m, threads=threads),
             "out": str(out / "folds" / m / s), "realizations": realizations, "seed": seed, "threads": threads}
            for m in modes for s in subjects]
    results = _run_jobs(jobs, workers, use_ray, progress)
    table = aggregate_loso(results, modes)
    report = {"protocol": "P1 LOSO", "classes": list(dataset.classes), "subjects": subjects,
              "realizations": realizations, "seed": seed, "train_config": config.to_dict(),
              "dataset_sha256": dataset.sha256(), "table": table, "folds": results}
    _write(out / "loso.json", json.dumps(report, indent=2))
    masking_figure(out, table, f"LOSO, {len(subjects)} folds, {len(dataset)} windows")
    _write(out / "loso.md", "# P1: LOSO recognition and occlusion robustness (simulation)\n\n"
           f"{len(subjects)} folds, {len(dataset.classes)} classes ({', '.join(dataset.classes)}), "
           f"{len(dataset)} windows. Clean: mean ± std over folds. Occlusions: mean ± std over {realizations} "
           "realizations of the accuracy pooled over all held-out windows. Percent.\n\n" + markdown_table(table) + "\n\n"
           + MASKING_LINK + "\n")
    return report


MASKING_NAME = "masking_curves.png"
MASKING_LINK = f"![Accuracy against the random masking ratio per training mode, and the structured occlusions]({MASKING_NAME})"


def masking_figure(out_dir: str | os.PathLike, table: dict, title: str = "") -> Path:
    """``masking_curves.png`` in ``out_dir``: accuracy vs masking ratio per mode (``sg.recognition.plots``)."""
    from sg.recognition.plots import masking_curves

    return masking_curves(Path(out_dir) / MASKING_NAME, table, COLUMNS, COLUMN_TITLES, MODE_TITLES, title=title)


def _write(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def build_parser() -> argparse.ArgumentParser:
    """The ``python -m sg.recognition.evaluate`` argument parser."""
    from sg.recognition.train import TrainConfig

    p = make_parser("python -m sg.recognition.evaluate", "Evaluate recognition and occlusion robustness (P1, paper Tables 1 and 6; "
                                            "docs/protocols.md).")
    p.add_argument("--data", required=True, default=argparse.SUPPRESS,
                   help="windows to evaluate on / run LOSO over (.npz, sg-windows/1)")
    p.add_argument("--out", required=True, default=argparse.SUPPRESS,
                   help="output folder for eval.json/eval.md or loso.json/loso.md")
    p.add_argument("--checkpoint", nargs="+", default=None, metavar="CHECKPOINT",
                   help="score these trained models on --data (no training), one table row each; unset: --loso is "
                        "needed")
    p.add_argument("--loso", action="store_true", help="run leave-one-subject-out training + evaluation")
    p.add_argument("--modes", default=",".join(TRAINING_MODES), help="LOSO training modes, comma-separated")
    p.add_argument("--subjects", default="", help="LOSO: held-out subjects to run, comma-separated (empty: all)")
    p.add_argument("--classes", nargs="+", action=NameList, default=[], metavar="NAME",
                   help="LOSO: classes, space- or comma-separated, or a count N for the first N of the dataset's "
                        "classes; unset: all of them")
    p.add_argument("--config", choices=("paper", "small"), default="paper", help="LOSO model size")
    p.add_argument("--epochs", type=int, default=80, help="LOSO training epochs per fold")
    p.add_argument("--batch-size", type=int, default=64, help="LOSO batch size")
    p.add_argument("--lr", type=float, default=0.05, help="LOSO peak learning rate")
    p.add_argument("--warmup-epochs", type=int, default=TrainConfig().warmup_epochs, help="LOSO linear lr warm-up")
    p.add_argument("--cons-warmup-epochs", type=int, default=LossConfig().cons_warmup_epochs,
                   help="LOSO occlusion_consistency: epochs over which the consistency weight ramps to full")
    p.add_argument("--precision", choices=("auto", "bf16", "fp32"), default="auto",
                   help="LOSO training: auto: bf16 autocast when the CPU has AMX/AVX512-BF16, else fp32")
    p.add_argument("--train-seed", type=int, default=42, help="LOSO training seed")
    p.add_argument("--realizations", type=int, default=3, help="independent realizations per occlusion")
    p.add_argument("--seed", type=int, default=0, help="seed of the occlusion realizations")
    p.add_argument("--workers", type=int, default=0,
                   help="parallel fold processes (0: one per CPU core, at most one per fold)")
    p.add_argument("--threads", type=int, default=0,
                   help="torch CPU threads per fold process, or for --checkpoint scoring (0: automatic; LOSO: cores / "
                        "workers; scoring: 1 when other processes already fill the cores, else all cores)")
    p.add_argument("--ray", action="store_true", help="run the folds on a Ray cluster (RAY_ADDRESS, or local Ray)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _score_checkpoints(args: argparse.Namespace, data: WindowDataset, out: Path) -> int:
    """``--checkpoint A [B ...]``: one table row per model (named by its training mode), one masking plot."""
    table, models = {}, []
    for path in args.checkpoint:
        model, meta = load_model(path)
        rows = data
        if list(meta["classes"]) != list(data.classes):
            from sg.recognition.train import select_classes
            rows = select_classes(data, tuple(meta["classes"]))
        features = FeatureConfig(**meta.get("feature_config", {}))
        result = evaluate_model(model, rows, args.realizations, args.seed, features)
        name = meta.get("train_config", {}).get("mode", "model")
        if name in table:
            name = f"{name} ({Path(path).stem})"
        t = temperature_of(meta, path)
        diagram = out / ("reliability.png" if len(args.checkpoint) == 1 else f"reliability_{len(models)}.png")
        cal = calibration_summary(model, rows, t, features, diagram=diagram,
                                  title=f"{Path(path).name} on {Path(args.data).name}: {len(rows)} windows")
        table[name] = result
        models.append({"row": name, "checkpoint": str(path), "weights_sha256": meta["weights_sha256"],
                       "classes": meta["classes"], "train_config": meta.get("train_config", {}), "result": result,
                       "calibration": cal, "reliability_diagram": diagram.name})
    report = {"data": args.data, "realizations": args.realizations, "seed": args.seed, "models": models}
    if len(models) == 1:
        report.update({k: models[0][k] for k in ("checkpoint", "weights_sha256", "classes", "result", "calibration")})
    _write(out / "eval.json", json.dumps(report, indent=2))
    md = markdown_table(table)
    masking_figure(out, table, f"{Path(args.data).name}: {models[0]['result']['n']} windows")
    cal_md = "\n".join(
        f"Calibration of {m['row']} (fused head, 15 equal-width bins): ECE {100 * m['calibration']['ece']:.2f}% at the "
        f"checkpoint's temperature {m['calibration']['temperature']:.3f} "
        f"({100 * m['calibration']['ece_uncalibrated']:.2f}% at T = 1); mean top-1 confidence "
        f"{m['calibration']['mean_confidence']:.3f} ({m['calibration']['mean_confidence_uncalibrated']:.3f} at T = 1). "
        f"Reliability diagram: {m['reliability_diagram']}." for m in models)
    shas = ", ".join(m["weights_sha256"][:12] for m in models)
    classes_md = per_class_markdown(models)
    _write(out / "eval.md", f"# Recognition on {args.data}\n\nModel(s) {shas}, {models[0]['result']['n']} windows. "
           f"Percent; occlusions mean ± std over {args.realizations} realizations.\n\n{md}\n\n{cal_md}\n\n"
           f"{classes_md}\n\n"
           f"{MASKING_LINK}\n\n" + "\n".join(f"![Reliability diagram]({m['reliability_diagram']})" for m in models) + "\n")
    print(md)
    print(cal_md)
    print(classes_md)
    return 0


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    args = build_parser().parse_args(argv)
    if bool(args.checkpoint) == bool(args.loso):
        print("error: give exactly one of --checkpoint or --loso", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        data = WindowDataset.load(args.data)
        if args.checkpoint:
            from sg.core.cli import auto_threads
            torch.set_num_threads(args.threads or auto_threads())
            return _score_checkpoints(args, data, out)
        from sg.recognition.train import TrainConfig, _parse_classes
        modes = [m.strip() for m in args.modes.split(",") if m.strip()]
        bad = sorted(set(modes) - set(TRAINING_MODES))
        if bad:
            print(f"error: --modes {bad} unknown; choose from {list(TRAINING_MODES)}", file=sys.stderr)
            return 2
        config = TrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, seed=args.train_seed,
                             warmup_epochs=args.warmup_epochs, precision=args.precision,
                             loss=LossConfig(cons_warmup_epochs=args.cons_warmup_epochs),
                             classes=_parse_classes(",".join(args.classes), data),
                             model=ModelConfig.paper() if args.config == "paper" else ModelConfig.small())
        subjects = [s.strip() for s in args.subjects.split(",") if s.strip()] or None
        report = loso(data, config, out, modes=modes, subjects=subjects, realizations=args.realizations,
                      seed=args.seed, workers=args.workers or None, threads=args.threads or None,
                      use_ray=args.ray, progress=not args.no_progress)
        print(markdown_table(report["table"]))
        return 0
    except (WindowDatasetError, CheckpointError, ValueError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
