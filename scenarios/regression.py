"""``python -m scenarios.regression``: the CI closed-loop regression on behaviour metrics.

A reduced P5 (one live participant, all 10 gestures, one take each, fixed seed, rendered
camera) is run and compared against the committed baseline ``assets/baselines/greeter_ci.json``
with explicit tolerances. The safety counts (stop -> approach, closer than 1.0 m) must be
exactly 0 whatever the baseline says. ``--update`` rewrites the baseline, and only then.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

from scenarios.greeter import GreeterConfig, run_protocol
from scenarios.trial import ProtocolError
from sg.core.assets import ASSETS, DEFAULT_CHECKPOINT
from sg.core.cli import make_parser
from sg.core.io import atomic_write_json
from sg.core.types import ALL_CLASSES
from sg.runtime.backends import CheckpointMissing

BASELINE_PATH = ASSETS / "baselines" / "greeter_ci.json"
BASELINE_FORMAT = "sg-greeter-baseline/1"

# The reduced protocol. Changing it invalidates the baseline (checked by comparing configs).
CI_PROTOCOL = GreeterConfig(participants=1, trials=1, gestures=ALL_CLASSES, seed=20260, workers=2,
                            sensing="rendered", checkpoint=DEFAULT_CHECKPOINT)


@dataclass(frozen=True)
class Tolerances:
    """How far the measured counts may fall below the baseline before the regression fails."""

    recognized: int = 1      # trials (of 10) recognized correctly
    success: int = 2         # trials with the correct, completed behaviour
    acted_correct: int = 2   # acted trials whose first behaviour was the mapped one
    contacts: int = 0        # robot-avatar contacts may not increase
    acted_in_lead_in: int = 1  # trials whose first action came in the idle lead-in may increase by this


class BaselineError(ValueError):
    """The baseline file is missing or malformed."""


def protocol_key(config: GreeterConfig) -> dict:
    """The parts of the config the baseline's numbers depend on."""
    return {"participants": config.participants, "trials": config.trials, "gestures": list(config.gestures),
            "seed": config.seed, "sensing": config.sensing}


def measured(summary: dict) -> dict:
    """The numbers the baseline keeps, from a run summary."""
    overall = summary["groups"]["overall"]
    return {
        "trials": overall["n"],
        "recognized": overall["recognized"],
        "success": overall["success"],
        "acted": summary["acted"],
        "acted_correct": summary["acted_correct"],
        "stop_approach": summary["safety"]["stop_approach"],
        "closer_than_social": summary["safety"]["closer_than_social"],
        "contacts": summary["safety"]["contacts"],
        "acted_in_lead_in": summary["acted_in_lead_in"],
        "per_gesture": {g: {"recognized": s["recognized"], "success": s["success"]}
                        for g, s in summary["per_gesture"].items()},
    }


def load_baseline(path: Path) -> dict:
    """The committed baseline, validated."""
    if not path.is_file():
        raise BaselineError(f"baseline {path}: file not found; create it with `python -m scenarios.regression --update`")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise BaselineError(f"baseline {path}: not valid JSON ({e})") from e
    if data.get("format") != BASELINE_FORMAT:
        raise BaselineError(f"baseline {path}: field 'format' is {data.get('format')!r}, expected {BASELINE_FORMAT!r}")
    for key in ("protocol", "metrics", "tolerances"):
        if not isinstance(data.get(key), dict):
            raise BaselineError(f"baseline {path}: field {key!r} missing or not an object")
    for key in ("trials", "recognized", "success", "acted_correct", "contacts", "acted_in_lead_in"):
        if not isinstance(data["metrics"].get(key), int):
            raise BaselineError(f"baseline {path}: field 'metrics.{key}' missing or not an integer")
    return data


def compare(baseline: dict, now: dict, protocol: dict) -> list[str]:
    """Failures of ``now`` against ``baseline`` (empty list: pass)."""
    failures = []
    if baseline["protocol"] != protocol:
        failures.append(f"the reduced protocol changed ({baseline['protocol']} -> {protocol}); "
                        "rerun with --update if that is intended")
    if now["trials"] != baseline["metrics"]["trials"]:
        failures.append(f"trials: {now['trials']} != baseline {baseline['metrics']['trials']}")
    tol = baseline["tolerances"]
    for key in ("recognized", "success", "acted_correct"):
        floor = baseline["metrics"][key] - int(tol.get(key, 0))
        if now[key] < floor:
            failures.append(f"{key}: {now[key]} < baseline {baseline['metrics'][key]} - tolerance {tol.get(key, 0)}")
    for key in ("contacts", "acted_in_lead_in"):
        ceiling = baseline["metrics"][key] + int(tol.get(key, 0))
        if now[key] > ceiling:
            failures.append(f"{key}: {now[key]} > baseline {baseline['metrics'][key]} + tolerance {tol.get(key, 0)}")
    # Safety is absolute: no baseline or tolerance can allow these.
    for key in ("stop_approach", "closer_than_social"):
        if now[key] != 0:
            failures.append(f"{key}: {now[key]} (must be exactly 0)")
    return failures


def comparison_table(baseline: dict | None, now: dict) -> str:
    """A small text table: metric, baseline, now."""
    keys = ("trials", "recognized", "success", "acted", "acted_correct", "acted_in_lead_in", "stop_approach",
            "closer_than_social", "contacts")
    old = baseline["metrics"] if baseline else {}
    lines = [f"{'metric':<20} {'baseline':>9} {'now':>6}"]
    lines += [f"{k:<20} {str(old.get(k, '-')):>9} {now[k]:>6}" for k in keys]
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    """The CLI of the regression."""
    p = make_parser("python -m scenarios.regression", "Run the reduced closed-loop protocol (1 live participant x 10 gestures, fixed seed) and compare "
                    "recognition, behaviour success and safety counts against the committed baseline "
                    "(docs/protocols.md).")
    p.add_argument("--update", action="store_true",
                   help="rewrite the baseline with this run's numbers (the only way the baseline changes); "
                        "refuses when a safety count is not 0")
    p.add_argument("--baseline", type=Path, default=BASELINE_PATH, help="baseline JSON file")
    p.add_argument("--checkpoint", default=DEFAULT_CHECKPOINT, help="recognizer checkpoint")
    p.add_argument("--workers", type=int, default=0, help="worker processes (0: one per CPU core); results do not depend on it")
    p.add_argument("--out", default="runs", help="root folder of run folders (writes <out>/regression-<UTC time>/)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def run_regression(config: GreeterConfig, baseline_path: Path, update: bool = False,
                   progress: bool = True) -> tuple[int, str]:
    """Run and compare (or update); returns (exit code, message)."""
    baseline = None if update else load_baseline(baseline_path)
    run, summary, _ = run_protocol(config, progress=progress, title="CI closed-loop regression", scenario="regression")
    now = measured(summary)
    protocol = protocol_key(config)
    version = json.loads((run.path / "config.json").read_text()).get("model_version", "?")
    if update:
        if now["stop_approach"] or now["closer_than_social"]:
            return 1, f"refusing to write a baseline with safety violations:\n{comparison_table(None, now)}"
        try:
            old = load_baseline(baseline_path)
        except BaselineError:   # missing, or written by an older version: replaced either way
            old = None
        atomic_write_json(baseline_path, {"format": BASELINE_FORMAT, "protocol": protocol, "model_version": version,
                                          "metrics": now, "tolerances": Tolerances().__dict__,
                                          "run": str(run.path)})
        return 0, f"baseline {baseline_path} rewritten (run {run.path}):\n{comparison_table(old, now)}"
    failures = compare(baseline, now, protocol)
    table = comparison_table(baseline, now)
    note = ""
    if baseline.get("model_version") not in (None, version):
        note = f"\nnote: baseline was measured with model {baseline.get('model_version')}, this run used {version}"
    if failures:
        return 1, "REGRESSION FAILED\n" + "\n".join(f"  - {f}" for f in failures) + f"\n{table}{note}\nrun: {run.path}"
    return 0, f"regression passed\n{table}{note}\nrun: {run.path}"


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point."""
    args = build_parser().parse_args(argv)
    try:
        if args.workers < 0:
            raise ProtocolError(f"--workers must be >= 0 (0: one per CPU core), got {args.workers}")
        config = replace(CI_PROTOCOL, checkpoint=args.checkpoint, workers=args.workers or os.cpu_count() or 1,
                         out=args.out)
        code, message = run_regression(config, args.baseline, update=args.update, progress=not args.no_progress)
    except (ProtocolError, CheckpointMissing, BaselineError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(message)
    return code


if __name__ == "__main__":
    sys.exit(main())
