"""Command line for a segment store: ``python -m sg.adaptation.segments list|show|export|check|label|review --store DIR``.

A week of deployment in four commands: ``list`` what was mined, ``label`` it (cloud video
model, or the simulation oracle), ``review`` every proposed label, and ``export`` the verified
clips as an ``sg-windows/1`` file for ``python -m sg.adaptation.adapt``.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from typing import Sequence

from sg.adaptation.labeling.base import MIN_CLIP_S, LabelingError, label_store
from sg.adaptation.segments.store import SegmentRecord, SegmentStore, SegmentStoreError
from sg.core.cli import NameList
from sg.core.types import ALL_CLASSES


def _labels_by_segment(store: SegmentStore) -> dict[str, list]:
    out: dict[str, list] = collections.defaultdict(list)
    for lab in store.labels():
        out[lab.segment_id].append(lab)
    return out


def _record_json(rec: SegmentRecord, labels: Sequence) -> dict:
    return {
        "segment_id": rec.segment_id, "session": rec.session, "track_id": rec.track_id, "t_start": rec.t_start,
        "t_end": rec.t_end, "duration": rec.duration, "model_version": rec.model_version, "u": rec.u,
        "u_terms": list(rec.u_terms), "predictions": list(rec.predictions), "n_frames": rec.n_frames,
        "clip": str(rec.clip_path), "skeleton": str(rec.skeleton_path), "status": rec.status,
        "labels": [
            {"label_id": lab.label_id, "t_start": lab.t_start, "t_end": lab.t_end, "label": lab.label, "source": lab.source,
             "kept": lab.kept, "drop_reason": lab.drop_reason, "decision": lab.decision, "final_label": lab.final_label,
             "reviewer": lab.reviewer, "note": lab.note}
            for lab in labels
        ],
    }


def cmd_list(store: SegmentStore, args: argparse.Namespace) -> int:
    """One line per segment; damaged clips are listed with their problem, never fatal."""
    records = store.records(verify=not args.no_verify, session=args.session)
    labels = _labels_by_segment(store)
    if args.json:
        print(json.dumps([_record_json(r, labels.get(r.segment_id, [])) for r in records], indent=1))
        return 0
    print(f"{'segment':<44} {'track':>5} {'start s':>8} {'dur s':>6} {'u':>5}  {'H/logK':>6} {'D~':>5} {'1-c':>5}  "
          f"{'top prediction':<16} {'clips':>5} {'kept':>4} {'ok':>3}  status")
    problems = 0
    for r in records:
        labs = labels.get(r.segment_id, [])
        top = collections.Counter(r.predictions).most_common(1)[0][0] if r.predictions else "-"
        verified = sum(lab.verified_label is not None for lab in labs)
        problems += not r.ok
        print(f"{r.segment_id:<44} {r.track_id:>5} {r.t_start:>8.2f} {r.duration:>6.2f} {r.u:>5.2f}  "
              f"{r.u_terms[0]:>6.2f} {r.u_terms[1]:>5.2f} {r.u_terms[2]:>5.2f}  {top:<16} {len(labs):>5} "
              f"{sum(lab.kept for lab in labs):>4} {verified:>3}  {r.status}")
    print(f"{len(records)} segments, {problems} with damaged files")
    return 0


def cmd_show(store: SegmentStore, args: argparse.Namespace) -> int:
    """Everything the store knows about one segment."""
    rec = store.record(args.segment_id)
    info = _record_json(rec, store.labels(segment_id=rec.segment_id))
    info["meta"] = rec.meta
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    for key in ("segment_id", "session", "track_id", "t_start", "t_end", "duration", "model_version", "u", "u_terms",
                "n_frames", "clip", "skeleton", "status"):
        print(f"{key:>14}: {info[key]}")
    print(f"{'clip frames':>14}: {rec.clip_frames} at {rec.clip_fps:g} fps, {rec.clip_t0:.2f}-{rec.clip_t1:.2f} s")
    windows = rec.meta.get("windows", [])
    if windows:
        print("\n  window end s  prediction        conf     u   H/logK   D~    1-c")
        for w in windows:
            e, d, c = w["u_terms"]
            print(f"  {w['t_end']:>12.2f}  {w['label']:<16} {w['confidence']:>5.2f} {w['u']:>5.2f}  {e:>6.2f} {d:>5.2f} {c:>5.2f}")
    if info["labels"]:
        print("\n  label  clip s          label            source                         kept  decision   final")
        for lab in info["labels"]:
            print(f"  {lab['label_id']:>5}  {lab['t_start']:>6.2f}-{lab['t_end']:<7.2f} {lab['label']:<16} {lab['source']:<30} "
                  f"{'yes' if lab['kept'] else 'no':>4}  {lab['decision'] or '-':<9}  {lab['final_label'] or '-'}")
    return 0


def cmd_export(store: SegmentStore, args: argparse.Namespace) -> int:
    """Write the verified clips as an sg-windows/1 training file."""
    from sg.adaptation.segments.dataset import verified_windows

    data, summary = verified_windows(store, tuple(args.classes), args.window, args.stride, args.min_clip_s)
    data.save(args.out)
    print(f"wrote {args.out}: {summary.windows} windows from {summary.clips_used} verified clips "
          f"(skipped {summary.skipped_unhealthy} damaged, {summary.skipped_too_few_frames} too short for a window, "
          f"{summary.skipped_unknown_class} outside the vocabulary)")
    return 0


def cmd_check(store: SegmentStore, args: argparse.Namespace) -> int:
    """Index integrity, damaged segments and orphaned files; exit status 1 when anything is wrong."""
    integrity = store.integrity_check()
    damaged = [r for r in store.records(verify=True) if not r.ok]
    orphans = store.orphans()
    print(f"index: {integrity}")
    for r in damaged:
        print(f"damaged: {r.segment_id}: {r.status}")
    for p in orphans:
        print(f"orphan: {p}")
    if args.sweep and orphans:
        store.sweep()
        print(f"removed {len(orphans)} orphaned files")
        orphans = []
    return int(integrity != "ok" or bool(damaged) or bool(orphans))


def cmd_label(store: SegmentStore, args: argparse.Namespace) -> int:
    """Propose single-action clips for every unlabelled segment."""
    if args.labeler == "oracle":
        from sg.adaptation.labeling.oracle import GroundTruth, OracleConfig, OracleLabeler

        if not args.ground_truth:
            raise LabelingError("--labeler oracle needs --ground-truth FILE (written by the simulation scenario)")
        labeler = OracleLabeler(GroundTruth.load(args.ground_truth),
                                OracleConfig(wrong_label_rate=args.wrong_label_rate, boundary_jitter_s=args.jitter,
                                             classes=tuple(args.classes), seed=args.seed))
    else:
        from sg.adaptation.labeling.cloud import CloudConfig, CloudVideoLabeler

        labeler = CloudVideoLabeler(store, CloudConfig(model=args.model, api_key_env=args.api_key_env,
                                                       classes=tuple(args.classes)))
    summary = label_store(store, labeler, min_clip_s=args.min_clip_s, relabel=args.relabel)
    print(f"labelled {summary.segments} segments: {summary.clips} clips, {summary.kept} of at least "
          f"{args.min_clip_s:g} s kept" + (f"; failed: {', '.join(summary.failed)}" if summary.failed else ""))
    return int(bool(summary.failed))


def cmd_review(store: SegmentStore, args: argparse.Namespace) -> int:
    """Verify every pending kept clip, by a person at the terminal or automatically against ground truth."""
    if args.auto:
        from sg.adaptation.labeling.oracle import GroundTruth
        from sg.adaptation.labeling.review import AutoReviewer

        if not args.ground_truth:
            raise LabelingError("--auto needs --ground-truth FILE")
        reviewer = AutoReviewer(store, GroundTruth.load(args.ground_truth), accuracy=args.accuracy, seed=args.seed)
    else:
        from sg.adaptation.labeling.review import TerminalReviewer

        reviewer = TerminalReviewer(store, classes=tuple(args.classes), reviewer=args.reviewer)
    s = reviewer.review()
    print(f"accepted {s.accepted}, rejected {s.rejected}, relabelled {s.relabelled}, skipped {s.skipped}")
    return 0


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Every option's default in its help; the description keeps its own line breaks."""


CLASSES_HELP = "space- or comma-separated, or a count N for the first N of the vocabulary"


def build_parser() -> argparse.ArgumentParser:
    """The argparse tree of all subcommands."""
    p = argparse.ArgumentParser(prog="python -m sg.adaptation.segments", formatter_class=_HelpFormatter,
                                description=__doc__ + "\nThe store's format: docs/architecture.md; the loop around "
                                            "it: docs/protocols.md, P4.\n")
    sub = p.add_subparsers(dest="command", required=True)

    def add(name: str, help_: str) -> argparse.ArgumentParser:
        sp = sub.add_parser(name, help=help_, description=help_, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        sp.add_argument("--store", required=True, default=argparse.SUPPRESS,
                        help="segment store folder (holds index.sqlite, clips/, skeletons/)")
        return sp

    sp = add("list", "list the mined segments with u, its three terms, labels and file health")
    sp.add_argument("--session", default=None, help="only segments of this deployment session; unset: every session")
    sp.add_argument("--no-verify", action="store_true", help="skip the sha256 check of every clip and skeleton file")
    sp.add_argument("--json", action="store_true", help="print JSON instead of a table")
    sp.set_defaults(func=cmd_list)

    sp = add("show", "show one segment: metadata, per-window predictions, proposed labels and decisions")
    sp.add_argument("segment_id", help="the segment's id, as printed by list")
    sp.add_argument("--json", action="store_true", help="print JSON instead of text")
    sp.set_defaults(func=cmd_show)

    sp = add("export", "write the verified clips as an sg-windows/1 dataset for python -m sg.adaptation.adapt")
    sp.add_argument("--out", required=True, default=argparse.SUPPRESS, help="output .npz file (written atomically)")
    sp.add_argument("--classes", nargs="+", action=NameList, default=list(ALL_CLASSES), metavar="NAME",
                    help=f"class vocabulary of the dataset, in label-index order, {CLASSES_HELP}")
    sp.add_argument("--window", type=int, default=16, help="frames per window (paper: 16)")
    sp.add_argument("--stride", type=int, default=8, help="frames between window starts (paper: 8)")
    sp.add_argument("--min-clip-s", type=float, default=MIN_CLIP_S, help="drop clips shorter than this (paper: 3 s)")
    sp.set_defaults(func=cmd_export)

    sp = add("check", "check the index and every file; exit status 1 when something is damaged or orphaned")
    sp.add_argument("--sweep", action="store_true", help="delete orphaned files (only while no miner writes the store)")
    sp.set_defaults(func=cmd_check)

    sp = add("label", "propose single-action clips for unlabelled segments")
    sp.add_argument("--labeler", choices=("cloud", "oracle"), default="cloud",
                    help="cloud: Gemini video model (needs google-genai and an API key); oracle: simulation ground truth")
    sp.add_argument("--classes", nargs="+", action=NameList, default=list(ALL_CLASSES), metavar="NAME",
                    help=f"vocabulary the labeler may use, {CLASSES_HELP}")
    sp.add_argument("--min-clip-s", type=float, default=MIN_CLIP_S, help="clips shorter than this are kept out (paper: 3 s)")
    sp.add_argument("--relabel", action="store_true", help="also relabel segments that already have labels (drops their decisions)")
    sp.add_argument("--model", default="gemini-2.5-flash", help="cloud: model name")
    sp.add_argument("--api-key-env", default="GEMINI_API_KEY", help="cloud: environment variable holding the API key")
    sp.add_argument("--ground-truth", default=None,
                    help="oracle: sg-ground-truth/1 JSON of the scripted sessions (unset: none; the oracle needs it)")
    sp.add_argument("--wrong-label-rate", type=float, default=0.056, help="oracle: fraction of wrong labels (paper: 5.6%%)")
    sp.add_argument("--jitter", type=float, default=0.3, help="oracle: std of clip-boundary jitter, seconds")
    sp.add_argument("--seed", type=int, default=0, help="oracle: random seed")
    sp.set_defaults(func=cmd_label)

    sp = add("review", "accept, reject or relabel every pending kept clip")
    sp.add_argument("--classes", nargs="+", action=NameList, default=list(ALL_CLASSES), metavar="NAME",
                    help=f"vocabulary offered for relabelling, {CLASSES_HELP}")
    sp.add_argument("--reviewer", default=None, help="name recorded with each decision; unset: the login name")
    sp.add_argument("--auto", action="store_true", help="simulation: decide against --ground-truth instead of asking")
    sp.add_argument("--ground-truth", default=None,
                    help="auto: sg-ground-truth/1 JSON of the scripted sessions (unset: none; --auto needs it)")
    sp.add_argument("--accuracy", type=float, default=1.0, help="auto: probability that the reviewer judges correctly")
    sp.add_argument("--seed", type=int, default=0, help="auto: random seed")
    sp.set_defaults(func=cmd_review)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    args = build_parser().parse_args(argv)
    classes = getattr(args, "classes", None)
    if classes and len(classes) == 1 and classes[0].isdigit():
        args.classes = list(ALL_CLASSES[:int(classes[0])])
    try:
        with SegmentStore(args.store, create=False) as store:
            return args.func(store, args)
    except (SegmentStoreError, LabelingError, ValueError, ImportError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
