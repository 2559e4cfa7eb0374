"""Labelling a segment store with a ``Labeler`` (``sg.core.interfaces``), and the label vocabulary."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

from sg.core.interfaces import Labeler
from sg.core.types import ALL_CLASSES

if TYPE_CHECKING:  # the store imports this module; only type hints go the other way
    from sg.adaptation.segments.store import SegmentStore

MIN_CLIP_S = 3.0  # paper Table 7: pseudo-label clips shorter than 3 s are discarded


class LabelingError(ValueError):
    """A labeler could not produce clips (bad response, unknown segment, missing ground truth)."""


@dataclass(frozen=True)
class LabelingSummary:
    """Counts of one labelling pass over a store (the paper: 271 clips, 71 kept after the 3 s rule)."""

    segments: int
    clips: int
    kept: int
    failed: tuple[str, ...] = ()  # segment ids whose labelling raised LabelingError


def normalize_label(name: str, classes: Sequence[str] = ALL_CLASSES) -> str | None:
    """Map a free-form class name ("Phone call", "thumbs-up") onto the vocabulary, or None."""
    key = "_".join(name.strip().lower().replace("-", " ").replace("_", " ").split())
    return key if key in classes else None


def label_store(
    store: "SegmentStore",
    labeler: Labeler,
    min_clip_s: float = MIN_CLIP_S,
    segment_ids: Sequence[str] | None = None,
    relabel: bool = False,
    progress: bool = True,
) -> LabelingSummary:
    """Label every healthy segment of a store (only unlabelled ones unless ``relabel``) and store the clips."""
    from tqdm import tqdm

    ids = list(segment_ids) if segment_ids is not None else [r.segment_id for r in store.records() if r.ok]
    n_seg = n_clips = n_kept = 0
    failed: list[str] = []
    for sid in tqdm(ids, desc="labelling", unit="segment", leave=False, disable=not progress or len(ids) < 20):
        if not relabel and store.labels(segment_id=sid):
            continue
        try:
            clips = labeler.label(store.load(sid))
        except LabelingError:
            failed.append(sid)
            continue
        rows = store.set_labels(sid, clips, min_clip_s=min_clip_s)
        n_seg += 1
        n_clips += len(rows)
        n_kept += sum(r.kept for r in rows)
    return LabelingSummary(n_seg, n_clips, n_kept, tuple(failed))
