"""``python -m sim.motion import``: convert motion files (or a video) to sg-recording/1, with a report each.

Every input becomes ``OUT/<participant>_<label>_<stem>.npz`` beside ``<same>.import.json`` (the
report) and ``<same>.sheet.png`` (the contact sheet). All inputs are converted before anything is
written, so a bad file leaves no half-imported set; bad input exits 2 with one line naming the
file and the field or line.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from sim.motion.importers.assemble import parse_phases
from sim.motion.importers.frame import SMOOTHERS, UNIT_SCALES, UP_ROTATIONS
from sim.motion.recording import LABELS

VIDEO_MODULE = "sim.motion.importers.video"


def _phases(value: str) -> tuple[float, float]:
    try:
        return parse_phases(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _fps(value: str) -> float:
    fps = float(value)
    if not (10.0 <= fps <= 240.0):
        raise argparse.ArgumentTypeError(f"must be in [10, 240] (sg-recording/1), got {value}")
    return fps


def add_import_parser(sub, formatter, func) -> argparse.ArgumentParser:
    """Add the ``import`` subcommand to ``sub`` (the subparsers of python -m sim.motion)."""
    p = sub.add_parser("import", formatter_class=formatter,
                       help="convert BVH / COCO-WholeBody JSON / MediaPipe Holistic JSON (or --video) to sg-recording/1",
                       description="Convert other people's recorded motion to sg-recording/1 (docs/importing.md). "
                                   "Each FILE gives OUT/<participant>_<label>_<stem>.npz with an import report "
                                   "(.import.json) and a contact sheet (.sheet.png) beside it.")
    p.add_argument("files", nargs="*", metavar="FILE", help=".bvh, or .json (COCO-WholeBody or MediaPipe Holistic sequence)")
    p.add_argument("--label", required=True, choices=LABELS, default=argparse.SUPPRESS, metavar="LABEL",
                   help=f"the gesture performed: one of {', '.join(LABELS)}")
    p.add_argument("--participant", required=True, default=argparse.SUPPRESS, help="participant id, e.g. p01")
    p.add_argument("--out", required=True, default=argparse.SUPPRESS, help="output folder (flat: --recordings reads it)")
    p.add_argument("--phases", type=_phases, action="append", default=None, metavar="START:END",
                   help="stroke phase in seconds of the output, repeatable; unset: one phase over the whole clip for a "
                        "gesture label, none for idle or unlabeled")
    p.add_argument("--rig", default=None, metavar="FILE.toml",
                   help="BVH joint map; unset: detected among sim/motion/importers/rigs/*.toml")
    p.add_argument("--fps", type=_fps, default=30.0, help="frame rate of the output (positions interpolated)")
    p.add_argument("--units", choices=sorted(UNIT_SCALES), default=None,
                   help="BVH length unit; unset: guessed from the skeleton's height")
    p.add_argument("--up", choices=sorted(UP_ROTATIONS), default=None,
                   help="source up axis; unset: guessed (BVH) or the JSON's 'up' (default z)")
    p.add_argument("--smooth", choices=SMOOTHERS, default="none",
                   help="smoothing of noisy estimator output: savgol (0.2 s, quadratic) or oneeuro")
    p.add_argument("--max-gap", type=float, default=0.25, metavar="S",
                   help="keypoint JSON: missing runs up to S seconds are interpolated; longer ones are refused "
                        "(inside the clip) or trimmed (at its ends)")
    p.add_argument("--video", default=None, metavar="CLIP.mp4",
                   help=f"also import a video clip through {VIDEO_MODULE}.import_video (MediaPipe Holistic, the pixels "
                        "extra); unset: no video")
    p.add_argument("--no-sheet", action="store_true", help="skip the contact-sheet PNG")
    p.set_defaults(func=func)
    return p


def _stem(path: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(path).stem) or "clip"


def _convert(path: str, args: argparse.Namespace):
    """(Recording, info) of one motion file, by its extension."""
    from sim.motion.importers import MotionImportError
    from sim.motion.importers.assemble import make_recording, recording_meta

    suffix = Path(path).suffix.lower()
    if not Path(path).is_file():
        raise MotionImportError(f"{path}: no such file")
    if suffix == ".bvh":
        from sim.motion.importers.bvh import import_bvh

        joints, info = import_bvh(path, rig=args.rig, units=args.units, up=args.up, fps=args.fps, smoothing=args.smooth)
    elif suffix == ".json":
        from sim.motion.importers.keypoints import import_keypoints_json

        joints, info = import_keypoints_json(path, fps=args.fps, up=args.up, smoothing=args.smooth, max_gap_s=args.max_gap)
    else:
        raise MotionImportError(f"{path}: unknown file type {suffix or '(none)'!r}; known: .bvh, .json")
    rec = make_recording(joints, args.fps, args.label, args.participant, recording_meta(Path(path).name, info),
                         args.phases, path)
    return rec, info


def _convert_video(args: argparse.Namespace):
    import dataclasses
    import importlib

    from sim.motion.importers import MotionImportError
    from sim.motion.importers.assemble import stroke_phases

    try:
        module = importlib.import_module(VIDEO_MODULE)
    except ModuleNotFoundError as exc:
        if exc.name == VIDEO_MODULE:
            raise MotionImportError(f"--video {args.video}: video import is not available ({VIDEO_MODULE} is not "
                                    "in this checkout)") from None
        raise MotionImportError(f"--video {args.video}: {exc}") from None
    rec, info = module.import_video(args.video, label=args.label, participant=args.participant, fps=args.fps,
                                    smoothing=args.smooth)
    if args.phases:
        rec = dataclasses.replace(rec, phases=stroke_phases(rec.label, rec.num_frames, rec.fps, args.phases, args.video))
    return rec, dict(info)


def run_import(args: argparse.Namespace) -> int:
    """Convert every input, then write recordings, reports and sheets; 2 with a message on bad input."""
    from sim.motion.importers import MotionImportError
    from sim.motion.importers.report import build_report, write_report, write_sheet
    from sim.motion.recording import RecordingError, save_recording

    inputs = list(args.files) + ([args.video] if args.video else [])
    if not inputs:
        print("error: import: give at least one FILE or --video CLIP", file=sys.stderr)
        return 2
    out = Path(args.out)
    names: dict[str, str] = {}
    converted = []
    try:
        for path in inputs:
            name = f"{args.participant}_{args.label}_{_stem(path)}"
            if name in names:
                raise MotionImportError(f"{path}: gives the same output name {name}.npz as {names[name]}; rename one")
            names[name] = path
            rec, info = _convert_video(args) if path == args.video and path not in args.files else _convert(path, args)
            report = build_report(rec, info, source=str(path), output=str(out / f"{name}.npz"))
            if not report["validate_recording"]["passed"]:
                write_report(out / f"{name}.import.json", report)
                raise RecordingError(f"{report['validate_recording']['error']} (report: {out / f'{name}.import.json'})")
            converted.append((name, rec, report))
    except (MotionImportError, RecordingError, ValueError, OSError, ImportError) as exc:   # ImportError: an extra not installed
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for name, rec, report in converted:
        path = save_recording(out / f"{name}.npz", rec)
        write_report(out / f"{name}.import.json", report)
        if not args.no_sheet:
            write_sheet(out / f"{name}.sheet.png", rec)
        hands = report.get("hands", "?")
        print(f"wrote {path} ({rec.num_frames} frames @ {rec.fps:g} fps from {report.get('source_fps', '?')}; "
              f"rig {report.get('rig', '-')}; hands {hands}; max bone CV {report['bone_summary']['max_cv']['cv']:.4f})")
    return 0
