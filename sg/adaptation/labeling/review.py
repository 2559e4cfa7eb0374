"""Verification of proposed labels: a terminal review by a person, or an automatic simulated reviewer.

Every decision (accept / reject / relabel) is written to the segment store next to the clip it
concerns; only accepted or relabelled clips are used for fine-tuning.
"""

from __future__ import annotations

import getpass
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence, TextIO

import cv2
import numpy as np

from sg.adaptation.labeling.base import normalize_label
from sg.adaptation.labeling.oracle import GroundTruth, stable_seed
from sg.adaptation.segments.store import LabelRecord, SegmentStore, SegmentStoreError
from sg.core.io import atomic_write_bytes
from sg.core.types import ALL_CLASSES


@dataclass(frozen=True)
class ReviewSummary:
    """Outcome of one review pass."""

    accepted: int = 0
    rejected: int = 0
    relabelled: int = 0
    skipped: int = 0

    def add(self, decision: str | None) -> "ReviewSummary":
        """Count one more decision (None = skipped)."""
        return ReviewSummary(
            self.accepted + (decision == "accept"), self.rejected + (decision == "reject"),
            self.relabelled + (decision == "relabel"), self.skipped + (decision is None),
        )


def keyframe_strip(frames: np.ndarray, times: np.ndarray, n: int = 6, height: int = 160) -> np.ndarray:
    """n evenly spaced frames side by side, each stamped with its time: (height, n*w, 3) RGB uint8."""
    if len(frames) == 0:
        raise ValueError("keyframe_strip: no frames in the clip span")
    idx = np.unique(np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int))
    tiles = []
    for i in idx:
        f = frames[i]
        w = max(1, int(round(f.shape[1] * height / f.shape[0])))
        tile = np.ascontiguousarray(cv2.resize(f, (w, height), interpolation=cv2.INTER_AREA))
        cv2.putText(tile, f"{times[i]:.1f}s", (4, height - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 0), 1, cv2.LINE_AA)
        tiles.append(tile)
    return np.concatenate(tiles, axis=1)


def write_keyframe_strip(store: SegmentStore, label: LabelRecord, n: int = 6, height: int = 160) -> Path:
    """Render the key frames of a proposed clip to ``keyframes/<segment>-<label_id>.png``; returns the path."""
    frames, times = store.read_clip(label.segment_id)
    inside = (times >= label.t_start) & (times <= label.t_end)
    if not inside.any():  # a clip narrower than one frame interval: show the nearest frame
        inside = np.abs(times - 0.5 * (label.t_start + label.t_end)) == np.abs(times - 0.5 * (label.t_start + label.t_end)).min()
    strip = keyframe_strip(frames[inside], times[inside], n=n, height=height)
    ok, png = cv2.imencode(".png", cv2.cvtColor(strip, cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"could not encode the key-frame strip of label {label.label_id}")
    path = store.keyframes_dir / f"{label.segment_id}-{label.label_id}.png"
    atomic_write_bytes(path, png.tobytes())
    return path


class TerminalReviewer:
    """Asks a person about each pending kept clip: [a]ccept, [r]eject, [l]abel <class>, [s]kip, [q]uit."""

    PROMPT = "[a]ccept  [r]eject  [l]abel <class>  [s]kip  [q]uit > "

    def __init__(
        self,
        store: SegmentStore,
        classes: Sequence[str] = ALL_CLASSES,
        reviewer: str | None = None,
        input_fn: Callable[[str], str] = input,
        out: TextIO = sys.stdout,
    ):
        self.store = store
        self.classes = tuple(classes)
        self.reviewer = reviewer or _user_name()
        self._input = input_fn
        self._out = out

    def review(self, labels: Sequence[LabelRecord] | None = None) -> ReviewSummary:
        """Review the given labels (default: every kept clip without a decision)."""
        todo = list(labels) if labels is not None else self.store.labels(kept=True, pending=True)
        summary = ReviewSummary()
        for i, lab in enumerate(todo):
            try:
                strip = write_keyframe_strip(self.store, lab)
                where = f"key frames: {strip}"
            except (SegmentStoreError, ValueError, OSError) as e:
                where = f"key frames unavailable ({e})"
            print(
                f"\n[{i + 1}/{len(todo)}] segment {lab.segment_id}  clip {lab.t_start:.2f}-{lab.t_end:.2f} s "
                f"({lab.duration:.1f} s)\n  proposed label: {lab.label}  (from {lab.source})\n  {where}",
                file=self._out,
            )
            decision = self._ask(lab)
            if decision == "quit":
                break
            summary = summary.add(decision)
        return summary

    def _ask(self, lab: LabelRecord) -> str | None:
        while True:
            try:
                answer = self._input(self.PROMPT).strip()
            except EOFError:
                return "quit"
            cmd, _, arg = answer.partition(" ")
            cmd = cmd.lower()
            if cmd in ("a", "accept"):
                self.store.decide(lab.label_id, "accept", reviewer=self.reviewer)
                return "accept"
            if cmd in ("r", "reject"):
                self.store.decide(lab.label_id, "reject", reviewer=self.reviewer)
                return "reject"
            if cmd in ("l", "label", "relabel"):
                name = normalize_label(arg, self.classes) if arg else None
                if name is None:
                    print(f"  unknown class {arg!r}; one of: {', '.join(self.classes)}", file=self._out)
                    continue
                decision = "accept" if name == lab.label else "relabel"
                self.store.decide(lab.label_id, decision, final_label=name, reviewer=self.reviewer)
                return decision
            if cmd in ("s", "skip"):
                return None
            if cmd in ("q", "quit"):
                return "quit"
            print("  answer a, r, l <class>, s or q", file=self._out)


class AutoReviewer:
    """Simulated reviewer: judges each label against ground truth, correct with probability ``accuracy``.

    A correct judgement accepts a label that matches the ground truth and rejects one that does
    not; an incorrect judgement does the opposite.
    """

    def __init__(self, store: SegmentStore, ground_truth: GroundTruth, accuracy: float = 1.0, seed: int = 0):
        if not 0.0 <= accuracy <= 1.0:
            raise ValueError(f"AutoReviewer accuracy must be in [0, 1], got {accuracy}")
        self.store = store
        self.ground_truth = ground_truth
        self.accuracy = float(accuracy)
        self.seed = int(seed)

    @property
    def reviewer(self) -> str:
        """The name recorded with each decision."""
        return f"auto(accuracy={self.accuracy:g},seed={self.seed})"

    def review(self, labels: Sequence[LabelRecord] | None = None) -> ReviewSummary:
        """Decide every given label (default: every kept clip without a decision)."""
        todo = list(labels) if labels is not None else self.store.labels(kept=True, pending=True)
        summary = ReviewSummary()
        segments = {}
        for lab in todo:
            if lab.segment_id not in segments:
                segments[lab.segment_id] = self.store.load(lab.segment_id)
            truth = self.ground_truth.label_between(segments[lab.segment_id], lab.t_start, lab.t_end)
            rng = np.random.default_rng(stable_seed(self.seed, lab.segment_id, f"{lab.t_start:.6f}", lab.label))
            judged_right = rng.random() < self.accuracy
            agrees = truth == lab.label
            decision = "accept" if agrees == judged_right else "reject"
            note = f"ground truth {truth}"
            self.store.decide(lab.label_id, decision, reviewer=self.reviewer, note=note)
            summary = summary.add(decision)
        return summary


def _user_name() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return "reviewer"
