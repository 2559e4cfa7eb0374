"""Simulation oracle labeler: ground truth of scripted sessions, with the cloud model's kinds of error.

The oracle sees what a video model would see (the segment's clip span), cuts it at the
ground-truth action boundaries, moves each boundary by Gaussian jitter and swaps the label for
a wrong class at a configurable rate (default 5.6%, the paper's 4 wrong of 71 cloud labels).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from sg.adaptation.labeling.base import LabelingError
from sg.core.types import ALL_CLASSES, LabeledClip, Segment

Interval = tuple[float, float, str]  # (t_start, t_end, label), seconds on the session clock


def stable_seed(*parts: object) -> int:
    """A process-independent 64-bit seed from strings/numbers (Python's hash() is salted per process)."""
    digest = hashlib.sha256("\x1f".join(str(p) for p in parts).encode()).digest()
    return int.from_bytes(digest[:8], "little")


def segment_span(segment: Segment) -> tuple[float, float]:
    """What a labeler sees: the RGB clip span when the miner recorded it, else the skeleton span."""
    t0 = float(segment.meta.get("clip_t0", segment.t_start))
    t1 = float(segment.meta.get("clip_t1", segment.t_end))
    return min(t0, segment.t_start), max(t1, segment.t_end)


@dataclass(frozen=True)
class GroundTruth:
    """Scripted action timelines, keyed by segment id, by "<session>/<track_id>" or by session."""

    timelines: Mapping[str, Sequence[Interval]]

    def __post_init__(self) -> None:
        for key, intervals in self.timelines.items():
            for i, iv in enumerate(intervals):
                if len(iv) != 3 or not float(iv[1]) > float(iv[0]):
                    raise LabelingError(f"ground truth {key!r}[{i}]: expected (t_start < t_end, label), got {iv!r}")

    def keys_for(self, segment: Segment) -> tuple[str, ...]:
        """Lookup keys tried in order for a segment."""
        session = str(segment.meta.get("session", ""))
        return segment.segment_id, f"{session}/{segment.track_id}", session

    def intervals(self, segment: Segment) -> list[Interval]:
        """The timeline that covers a segment; raises :class:`LabelingError` when none does."""
        for key in self.keys_for(segment):
            if key in self.timelines:
                return [(float(a), float(b), str(c)) for a, b, c in self.timelines[key]]
        raise LabelingError(f"segment {segment.segment_id}: no ground-truth timeline under keys {self.keys_for(segment)}")

    def label_between(self, segment: Segment, t0: float, t1: float) -> str | None:
        """The ground-truth label overlapping [t0, t1] the most, or None when nothing overlaps."""
        best, best_overlap = None, 0.0
        for a, b, label in self.intervals(segment):
            overlap = min(b, t1) - max(a, t0)
            if overlap > best_overlap:
                best, best_overlap = label, overlap
        return best

    def save(self, path: str | os.PathLike) -> None:
        """Write the timelines as JSON (atomic)."""
        from sg.core.io import atomic_write_bytes

        data = {k: [[float(a), float(b), str(c)] for a, b, c in v] for k, v in self.timelines.items()}
        atomic_write_bytes(Path(path), json.dumps({"format": "sg-ground-truth/1", "timelines": data}, indent=1).encode())

    @classmethod
    def load(cls, path: str | os.PathLike) -> "GroundTruth":
        """Read timelines written by :meth:`save`; raise :class:`LabelingError` naming the file and field."""
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, ValueError, RecursionError) as e:  # unreadable, not UTF-8, not JSON, nested too deeply
            raise LabelingError(f"{path}: not a readable ground-truth file "
                                f"({'nested too deeply' if isinstance(e, RecursionError) else e})") from None
        if not isinstance(data, dict) or data.get("format") != "sg-ground-truth/1":
            raise LabelingError(f"{path}: field format must be 'sg-ground-truth/1'")
        if not isinstance(data.get("timelines"), dict):
            raise LabelingError(f"{path}: field timelines must be an object")
        timelines = {}
        for key, intervals in data["timelines"].items():
            if not isinstance(intervals, list):
                raise LabelingError(f"{path}: field timelines[{key!r}] must be a list of [t_start, t_end, label]")
            timelines[key] = [_interval(f"{path}: field timelines[{key!r}][{i}]", iv) for i, iv in enumerate(intervals)]
        return cls(timelines)


def _interval(where: str, iv: object) -> Interval:
    """One loaded interval as (t_start, t_end, label): finite times in order and a string label."""
    if not isinstance(iv, list) or len(iv) != 3 or not isinstance(iv[2], str):
        raise LabelingError(f"{where}: expected [t_start, t_end, label], got {iv!r}")
    times = []
    for t in iv[:2]:
        if isinstance(t, bool) or not isinstance(t, (int, float)):
            raise LabelingError(f"{where}: times must be numbers, got {iv!r}")
        try:
            times.append(float(t))
        except OverflowError:  # an integer too large for a float
            times.append(math.inf)
    if not (math.isfinite(times[0]) and math.isfinite(times[1]) and times[1] > times[0]):
        raise LabelingError(f"{where}: expected finite t_start < t_end, got {iv!r}")
    return times[0], times[1], iv[2]


@dataclass(frozen=True)
class OracleConfig:
    """Error model of the simulated cloud labeler."""

    wrong_label_rate: float = 0.056    # paper: 4 of 71 kept cloud labels were wrong
    boundary_jitter_s: float = 0.3     # std of the Gaussian shift of every clip boundary
    classes: tuple[str, ...] = field(default=ALL_CLASSES)
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.wrong_label_rate <= 1.0:
            raise ValueError(f"OracleConfig.wrong_label_rate must be in [0, 1], got {self.wrong_label_rate}")
        if self.boundary_jitter_s < 0:
            raise ValueError(f"OracleConfig.boundary_jitter_s must be >= 0, got {self.boundary_jitter_s}")
        if len(self.classes) < 2:
            raise ValueError(f"OracleConfig.classes needs at least 2 classes, got {self.classes}")


class OracleLabeler:
    """Labels segments from the scripted ground truth, with boundary jitter and wrong labels."""

    def __init__(self, ground_truth: GroundTruth, config: OracleConfig = OracleConfig()):
        self.ground_truth = ground_truth
        self.config = config

    @property
    def source(self) -> str:
        """The name recorded with each proposed clip."""
        c = self.config
        return f"oracle(wrong={c.wrong_label_rate:g},jitter={c.boundary_jitter_s:g},seed={c.seed})"

    def label(self, segment: Segment) -> list[LabeledClip]:
        """One clip per ground-truth action inside the segment's span (short ones included)."""
        c = self.config
        # Seeded per segment, so the result does not depend on the order segments are labelled in.
        rng = np.random.default_rng(stable_seed(c.seed, segment.segment_id))
        span0, span1 = segment_span(segment)
        clips = []
        for a, b, label in sorted(self.ground_truth.intervals(segment)):
            s, e = max(a, span0), min(b, span1)
            if e <= s:
                continue
            s = float(np.clip(s + rng.normal(0.0, c.boundary_jitter_s), span0, span1))
            e = float(np.clip(e + rng.normal(0.0, c.boundary_jitter_s), span0, span1))
            wrong = rng.random() < c.wrong_label_rate
            if e <= s:
                continue
            if wrong:
                others = [k for k in c.classes if k != label]
                label = others[int(rng.integers(len(others)))]
            clips.append(LabeledClip(segment.segment_id, s, e, label, self.source))
        return clips
