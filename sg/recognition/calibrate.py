"""Fit (or refit) a checkpoint's temperature on held-out windows: ``python -m sg.recognition.calibrate``.

    python -m sg.recognition.calibrate --checkpoint model.safetensors --data data/lab.npz --subjects lab09,lab10

The validation windows are those of ``--subjects`` in ``--data`` (all of it without
``--subjects``), restricted to the checkpoint's classes. The weights are copied unchanged;
the metadata gains ``temperature`` and ``calibration`` (ECE/NLL before and after, the
validation subjects and dataset hash, the command line). Writes ``--out`` (default: the input,
replaced atomically) and the reliability diagram ``--diagram`` (default: ``<out>.reliability.png``).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import numpy as np
import torch

from sg.recognition.checkpoint import CheckpointError, load_model, save_checkpoint
from sg.recognition.features import FeatureConfig
from sg.recognition.windows import WindowDataset, WindowDatasetError


def calibrate_checkpoint(checkpoint: str | Path, data: WindowDataset, subjects: list[str] | None = None,
                         out: str | Path | None = None, diagram: str | Path | None = None,
                         command: str = "") -> dict:
    """Fit T for ``checkpoint`` on ``data`` (the ``subjects`` of it), write ``out``; returns the new metadata."""
    from sg.recognition.calibration import calibrate_model
    from sg.recognition.train import select_classes

    model, meta = load_model(checkpoint)
    if subjects:
        unknown = sorted(set(subjects) - set(data.subject.tolist()))
        if unknown:
            raise ValueError(f"--subjects: {unknown} not among the subjects of the data")
        data = data.subset(np.isin(data.subject, subjects))
    if list(data.classes) != list(meta["classes"]):
        data = select_classes(data, tuple(meta["classes"]))
    if len(data) == 0:
        raise ValueError("no validation windows of the checkpoint's classes")
    features = FeatureConfig(**meta.get("feature_config", {}))
    out = Path(out or checkpoint)
    diagram = Path(diagram) if diagram else out.with_suffix(".reliability.png")
    block = calibrate_model(model, data, features, subjects=subjects, diagram=diagram,
                            title=f"{Path(checkpoint).name} on {', '.join(subjects or ['all'])}: {len(data)} windows")
    block["calibration"]["command"] = command
    block["calibration"]["data_sha256"] = data.sha256()
    new_meta = {k: v for k, v in meta.items() if k not in ("format", "weights_sha256")}
    new_meta.update(block)
    save_checkpoint(out, model, new_meta)
    return new_meta


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Every option's default in its help; the description keeps its own line breaks."""


def build_parser() -> argparse.ArgumentParser:
    """The ``python -m sg.recognition.calibrate`` argument parser."""
    p = argparse.ArgumentParser(prog="python -m sg.recognition.calibrate", formatter_class=_HelpFormatter,
                                description=__doc__ + "\nCalibration in the checkpoint format: docs/architecture.md.\n")
    p.add_argument("--checkpoint", required=True, default=argparse.SUPPRESS,
                   help="checkpoint to calibrate (sg-checkpoint/1 safetensors)")
    p.add_argument("--data", required=True, default=argparse.SUPPRESS,
                   help="windows (.npz, sg-windows/1) holding the validation subjects")
    p.add_argument("--subjects", default="", help="comma-separated held-out subjects (empty: every window)")
    p.add_argument("--out", default=None, help="output checkpoint; unset: replace --checkpoint atomically")
    p.add_argument("--diagram", default=None, help="reliability diagram PNG; unset: <out>.reliability.png")
    p.add_argument("--threads", type=int, default=0,
                   help="torch CPU threads (0: automatic, 1 when other processes already fill the cores, else all "
                        "cores)")
    return p


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    from sg.core.cli import auto_threads

    args = build_parser().parse_args(argv)
    if args.threads < 0:
        print(f"error: --threads must be >= 0 (0: automatic), got {args.threads}", file=sys.stderr)
        return 2
    torch.set_num_threads(args.threads or auto_threads())
    subjects = [s.strip() for s in args.subjects.split(",") if s.strip()] or None
    try:
        data = WindowDataset.load(args.data)
        meta = calibrate_checkpoint(args.checkpoint, data, subjects, args.out, args.diagram,
                                    command=" ".join(shlex.quote(a) for a in ["python", "-m", "sg.recognition.calibrate",
                                                                              *(argv if argv is not None else sys.argv[1:])]))
    except (WindowDatasetError, CheckpointError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    c = meta["calibration"]
    print(json.dumps({"checkpoint": str(args.out or args.checkpoint), "temperature": meta["temperature"],
                      "ece_before": c["ece_before"], "ece_after": c["ece_after"], "nll_before": c["nll_before"],
                      "nll_after": c["nll_after"], "accuracy": c["accuracy"], "windows": c["windows"],
                      "val_subjects": c["val_subjects"]}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
