"""Command line: ``python -m sim.motion {build, sheet, separability, import}``.

- ``build --pool lab --out DIR``: write every take of a participant pool as sg-recording/1 files
  (DIR/<participant>/<gesture>_t<take>.npz) plus DIR/manifest.json;
- ``sheet --out FILE.png``: a contact sheet of every gesture for a few participants;
- ``separability``: how well simple classifiers separate the gestures across participants;
- ``import FILE... --label L --participant P --out DIR``: convert other people's recorded motion
  (BVH, COCO-WholeBody or MediaPipe Holistic JSON, or ``--video``) to sg-recording/1 files that
  ``python -m scenarios.greeter --recordings DIR`` replays, each with an import report and a
  contact sheet (docs/importing.md).
"""

from __future__ import annotations

import argparse
import sys
import zlib
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from sg.core.io import atomic_write_json, atomic_write_text
from sim.motion.capture import HAND_SOURCES, fingerless, pick_hands, tracker_jitter
from sim.motion.gestures import GESTURES, perform
from sim.motion.participants import POOL_SIZES, make_pool
from sim.motion.recording import save_recording
from sim.motion.styles import STYLE_MODES, restyle


def _gestures(value: str) -> list[str]:
    names = [g.strip() for g in value.split(",") if g.strip()]
    unknown = [g for g in names if g not in GESTURES]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown gesture(s) {unknown or value!r}; known: {', '.join(GESTURES)}")
    return names


def _positive_int(value: str) -> int:
    number = int(value)
    if number < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return number


def _scale(value: str) -> float:
    number = float(value)
    if not 0.25 <= number <= 4.0:
        raise argparse.ArgumentTypeError(f"must be in 0.25..4, got {value}")
    return number


def _jitter_deg(value: str) -> float:
    number = float(value)
    if not 0.0 <= number <= 30.0:
        raise argparse.ArgumentTypeError(f"must be in 0..30 degrees, got {value}")
    return number


def _build(args: argparse.Namespace) -> int:
    # Tempo and amplitude scaled past the pool's spread (lognormal, sigma 0.13 and 0.12) make people who move
    # slower, faster, smaller or larger than any the recognizer trained on, through the generator's own timing.
    people = [replace(p, tempo=p.tempo * args.tempo_scale, amplitude=p.amplitude * args.amplitude_scale)
              for p in make_pool(args.pool, args.participants)]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    jobs = [(p, g, k) for p in people for g in args.gestures for k in range(args.takes)]
    for person, gesture, take in tqdm(jobs, desc=f"pool {args.pool}", unit="take", disable=args.no_progress):
        seed = int(np.random.SeedSequence([zlib.crc32(f"{person.participant_id}/{gesture}".encode()), take])
                   .generate_state(1)[0])
        styled = restyle(person, gesture, args.styles, seed)
        rec = perform(styled, gesture, take, lead_in_s=args.lead_in, tail_s=args.tail, fps=args.fps)
        rec = tracker_jitter(fingerless(rec, pick_hands(args.hands, seed)), args.jitter_deg, seed)
        path = save_recording(out / person.participant_id / f"{gesture}_t{take:02d}.npz", rec)
        files.append({"path": str(path.relative_to(out)), "participant": person.participant_id, "label": gesture,
                      "take": take, "frames": rec.num_frames, "phases": rec.phases.tolist()})
    manifest = {
        "format": "sg-recording-set/1", "pool": args.pool, "fps": args.fps, "takes": args.takes,
        "styles": args.styles, "hands": args.hands,
        "tempo_scale": args.tempo_scale, "amplitude_scale": args.amplitude_scale, "jitter_deg": args.jitter_deg,
        "gestures": list(args.gestures),
        "participants": [{"participant_id": p.participant_id, **p.as_meta()} for p in people],
        "recordings": files,
    }
    atomic_write_json(out / "manifest.json", manifest, sort_keys=True)
    print(f"wrote {len(files)} recordings of {len(people)} participants to {out}")
    return 0


def _sheet(args: argparse.Namespace) -> int:
    from sim.motion.sheet import contact_sheet, write_png

    people = make_pool(args.pool)[: args.participants]
    path = write_png(args.out, contact_sheet(people, args.gestures, take=args.take))
    print(f"wrote {path}")
    return 0


def _separability(args: argparse.Namespace) -> int:
    from sim.motion.separability import SeparabilityConfig, report, run

    config = SeparabilityConfig(pool=args.pool, takes=args.takes, noise_px=args.noise_px, seed=args.seed,
                                classes=tuple(args.gestures))
    text = report(run(config, progress=not args.no_progress))
    print(text)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, text + "\n")
    return 0


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Every option's default in its help; the description keeps its own line breaks."""


class _Flatten(argparse.Action):
    """``--gestures wave stop`` and ``--gestures wave,stop`` alike: the lists ``_gestures`` returns, as one list."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, [g for v in values for g in v])


GESTURES_HELP = "space- or comma-separated"


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of ``python -m sim.motion``."""
    parser = argparse.ArgumentParser(prog="python -m sim.motion", formatter_class=_HelpFormatter,
                                     description=__doc__ + "\nThe pools and gestures: docs/protocols.md; the "
                                                 "sg-recording/1 format: docs/architecture.md.\n")
    sub = parser.add_subparsers(dest="command", required=True)
    pools = sorted(POOL_SIZES)
    defaults = argparse.ArgumentDefaultsHelpFormatter

    def progress_flags(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--no-progress", action="store_true", help="no progress bar")
        sp.add_argument("--quiet", dest="no_progress", action="store_true", help=argparse.SUPPRESS)  # older spelling

    build = sub.add_parser("build", help="write the recordings of a participant pool", formatter_class=defaults)
    build.add_argument("--pool", choices=pools, required=True, default=argparse.SUPPRESS,
                       help="participant pool (docs/protocols.md)")
    build.add_argument("--out", required=True, default=argparse.SUPPRESS,
                       help="output folder; files go to OUT/<participant>/<gesture>_t<take>.npz")
    build.add_argument("--takes", type=_positive_int, default=5, help="takes per participant and gesture")
    build.add_argument("--gestures", type=_gestures, nargs="+", action=_Flatten, default=list(GESTURES), metavar="NAME",
                       help=f"gestures to record, {GESTURES_HELP}")
    build.add_argument("--participants", type=_positive_int, default=None,
                       help="pool size override; unset: the pool's own size")
    build.add_argument("--fps", type=float, default=30.0, help="frame rate of the recordings")
    build.add_argument("--lead-in", type=float, default=1.0, help="idle seconds before each gesture, jittered per take")
    build.add_argument("--tail", type=float, default=1.0, help="idle seconds after each gesture, jittered per take")
    build.add_argument("--styles", choices=STYLE_MODES, default="natural",
                       help="natural: each person's own styles; without-held-out / held-out: the style split of "
                            "sim.motion.styles; any: each take in a style drawn from all of the gesture's styles")
    build.add_argument("--hands", choices=HAND_SOURCES, default="measured",
                       help="measured: the generator's hands; forearm / hand-frame: the relaxed template a finger-less "
                            "capture rig gives (sim.motion.capture); mixed: one of the three per take")
    build.add_argument("--tempo-scale", type=_scale, default=1.0,
                       help="multiply every participant's tempo (>1 faster: shorter phases, quicker waves)")
    build.add_argument("--amplitude-scale", type=_scale, default=1.0,
                       help="multiply every participant's gesture amplitude (>1 larger excursions)")
    build.add_argument("--jitter-deg", type=_jitter_deg, default=0.0,
                       help="a skeleton tracker's error (sim.motion.capture.tracker_jitter): each arm segment and the "
                            "head turned by wandering rotations of this many degrees per axis (0: none)")
    progress_flags(build)
    build.set_defaults(func=_build)

    sheet = sub.add_parser("sheet", help="draw a contact sheet PNG of every gesture for a few participants",
                           formatter_class=defaults)
    sheet.add_argument("--out", required=True, default=argparse.SUPPRESS, help="PNG file to write")
    sheet.add_argument("--pool", choices=pools, default="lab", help="pool to draw participants from")
    sheet.add_argument("--participants", type=_positive_int, default=4, help="how many participants, as columns")
    sheet.add_argument("--take", type=int, default=0, help="which take to draw")
    sheet.add_argument("--gestures", type=_gestures, nargs="+", action=_Flatten, default=list(GESTURES), metavar="NAME",
                       help=f"gestures to draw, as rows, {GESTURES_HELP}")
    sheet.set_defaults(func=_sheet)

    sep = sub.add_parser("separability", help="leave-participant-out accuracy of nearest-neighbour and linear baselines",
                         formatter_class=defaults)
    sep.add_argument("--pool", choices=pools, default="lab", help="pool to measure")
    sep.add_argument("--takes", type=_positive_int, default=3, help="takes per participant and gesture")
    sep.add_argument("--noise-px", type=float, default=2.0, help="std of Gaussian keypoint noise, pixels")
    sep.add_argument("--seed", type=int, default=0, help="seed of camera placement and noise")
    sep.add_argument("--gestures", type=_gestures, nargs="+", action=_Flatten, default=list(GESTURES), metavar="NAME",
                     help=f"classes to separate, {GESTURES_HELP}")
    sep.add_argument("--out", default=None, help="also write the Markdown report to this file; unset: print only")
    progress_flags(sep)
    sep.set_defaults(func=_separability)

    from sim.motion.importers.cli import add_import_parser

    add_import_parser(sub, defaults, func=_import)
    return parser


def _import(args: argparse.Namespace) -> int:
    from sim.motion.importers.cli import run_import

    return run_import(args)


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
