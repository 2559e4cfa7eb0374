"""The harness's fidelity record: the main job's behaviour success per sensing mode, from run folders.

    python -m scenarios.fidelity --ground-truth runs/A --rendered-modelled runs/B --rendered-fitted runs/C \\
        --pixels runs/D                       # writes assets/sensors/fidelity.json (atomically)

Each folder is a finished ``scenarios.greeter`` run (summary.json, config.json). The runs must share the
recognizer and the trial count, and each must be in the mode it is given for; the record names the model,
the runs and the date, and every greeter report quotes it (``scenarios.report.fidelity_line``). The gap
between the default mode (``rendered-fitted``) and ``pixels`` is the harness's fidelity figure.
"""

from __future__ import annotations

import json
import sys
from datetime import datetime, timezone
from pathlib import Path

from scenarios.report import FIDELITY_PATH
from sg.core.cli import make_parser
from sg.core.io import atomic_write_json

FIDELITY_FORMAT = "sg-fidelity/1"
MODES = {"ground-truth": ("ground-truth", None), "rendered-modelled": ("rendered", "modelled"),
         "rendered-fitted": ("rendered", "fitted"), "pixels": ("pixels", None)}   # mode -> (sensing, noise model)


class FidelityError(ValueError):
    """A run folder cannot be part of the record; the message names the folder and the field."""


def _run(folder: Path, mode: str) -> dict:
    try:
        summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
        config = json.loads((folder / "config.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise FidelityError(f"{folder}: not a finished greeter run ({exc})") from exc
    sensing, noise = MODES[mode]
    if config.get("sensing") != sensing:
        raise FidelityError(f"{folder}/config.json: field 'sensing' is {config.get('sensing')!r}, not {sensing!r} "
                            f"as --{mode} needs")
    if noise is not None and (config.get("world") or {}).get("noise_model") != noise:
        raise FidelityError(f"{folder}/config.json: field 'world.noise_model' is not {noise!r} as --{mode} needs")
    overall = summary.get("groups", {}).get("overall")
    if not overall or "success_rate" not in overall:
        raise FidelityError(f"{folder}/summary.json: missing field 'groups.overall.success_rate'")
    return {"folder": str(folder), "model_version": config.get("model_version"), "trials": int(overall["n"]),
            "success": float(overall["success_rate"]), "machine": config.get("machine", "")}


def fidelity_record(folders: dict[str, Path]) -> dict:
    """The record from one run folder per mode (``MODES``); FidelityError when they do not belong together."""
    runs = {mode: _run(Path(f), mode) for mode, f in folders.items()}
    for need in ("rendered-fitted", "pixels"):
        if need not in runs:
            raise FidelityError(f"--{need}: needed (the fidelity figure is their gap)")
    versions = {r["model_version"] for r in runs.values()}
    trials = {r["trials"] for r in runs.values()}
    if len(versions) != 1 or len(trials) != 1:
        raise FidelityError(f"the runs differ in model ({sorted(map(str, versions))}) or trial count ({sorted(trials)})")
    return {"format": FIDELITY_FORMAT,
            "what": "behaviour success of the same greeter trials per sensing mode; the gap between the default "
                    "(rendered-fitted) and pixels is the harness's fidelity figure",
            "model_version": versions.pop(), "trials": trials.pop(),
            "measured": datetime.now(timezone.utc).strftime("%Y-%m-%d"),
            "behaviour_success": {mode: round(r["success"], 4) for mode, r in runs.items()},
            "default": "rendered-fitted", "reference": "pixels",
            "runs": {mode: {"folder": r["folder"], "machine": r["machine"]} for mode, r in runs.items()}}


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    p = make_parser("python -m scenarios.fidelity",
                    "Write the harness's fidelity record (behaviour success per sensing mode of the same greeter "
                    "trials) from finished run folders; what it means: docs/sensing.md.")
    for mode in MODES:
        p.add_argument(f"--{mode}", type=Path, default=None, help=f"run folder in {mode} sensing; unset: not recorded")
    p.add_argument("--out", type=Path, default=FIDELITY_PATH, help="where the record is written")
    args = p.parse_args(argv)
    folders = {mode: getattr(args, mode.replace("-", "_")) for mode in MODES
               if getattr(args, mode.replace("-", "_")) is not None}
    try:
        record = fidelity_record(folders)
    except FidelityError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    atomic_write_json(args.out, record)
    s = record["behaviour_success"]
    print(f"wrote {args.out}: {', '.join(f'{m} {100 * v:.1f}%' for m, v in s.items())}; fidelity gap "
          f"{100 * (s['rendered-fitted'] - s['pixels']):+.1f} points (model {record['model_version']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
