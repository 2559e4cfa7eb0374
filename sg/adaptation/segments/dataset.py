"""Verified pseudo-labelled clips of a segment store as an ``sg-windows/1`` training set."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from sg.adaptation.labeling.base import MIN_CLIP_S
from sg.adaptation.segments.store import SegmentStore, SegmentStoreError
from sg.recognition.windows import WindowDataset, slice_windows

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ExportSummary:
    """What went into a pseudo-labelled dataset, and what was left out and why."""

    clips_used: int
    windows: int
    skipped_unhealthy: int     # clips whose segment files are missing or corrupt
    skipped_too_few_frames: int  # clips covering fewer skeleton frames than one window
    skipped_unknown_class: int   # verified label outside the requested vocabulary


def verified_windows(
    store: SegmentStore,
    classes: Sequence[str],
    window: int = 16,
    stride: int = 8,
    min_clip_s: float = MIN_CLIP_S,
) -> tuple[WindowDataset, ExportSummary]:
    """Every accepted or relabelled clip of at least ``min_clip_s``, cut into windows of its segment's skeleton.

    Subjects are "<session>/k<track>" (a deployment has no participant ids); the clip id of each
    window is "<segment_id>#<label_id>", so clip-level evaluation can regroup them.
    """
    classes = tuple(classes)
    records = {r.segment_id: r for r in store.records(verify=True)}
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("body", "hands", "face", "label", "subject", "clip")}
    used = unhealthy = few = unknown = 0
    image_size, n_body = None, None
    for lab in store.labels(kept=True, pending=False):
        name = lab.verified_label
        if name is None or lab.duration < min_clip_s:
            continue
        rec = records.get(lab.segment_id)
        if rec is None or not rec.ok:
            unhealthy += 1
            log.warning("clip %d skipped: segment %s is %s", lab.label_id, lab.segment_id, rec.status if rec else "missing")
            continue
        if name not in classes:
            unknown += 1
            continue
        try:
            seg = store.load(lab.segment_id)
        except SegmentStoreError as e:
            unhealthy += 1
            log.warning("clip %d skipped: %s", lab.label_id, e)
            continue
        inside = (seg.frames_t >= lab.t_start) & (seg.frames_t <= lab.t_end)
        body, hands, face = slice_windows(seg.body[inside], seg.hands[inside], seg.face[inside], T=window, stride=stride)
        if len(body) == 0:
            few += 1
            continue
        if image_size is None:
            image_size, n_body = tuple(seg.image_size), seg.body.shape[1]
        if seg.body.shape[1] != n_body:
            raise SegmentStoreError(f"segment {seg.segment_id}: field body has {seg.body.shape[1]} joints, others {n_body}")
        n = len(body)
        parts["body"].append(body)
        parts["hands"].append(hands)
        parts["face"].append(face)
        parts["label"].append(np.full(n, classes.index(name), np.int64))
        parts["subject"].append(np.full(n, f"{rec.session}/k{rec.track_id}"))
        parts["clip"].append(np.full(n, f"{lab.segment_id}#{lab.label_id}"))
        used += 1
    summary = ExportSummary(used, sum(len(b) for b in parts["body"]), unhealthy, few, unknown)
    if used == 0:
        raise SegmentStoreError(
            f"{store.root}: no verified clip of at least {min_clip_s:g} s yields a {window}-frame window "
            f"(skipped: {unhealthy} unhealthy, {few} too few frames, {unknown} outside the vocabulary)"
        )
    data = WindowDataset(
        body=np.concatenate(parts["body"]), hands=np.concatenate(parts["hands"]), face=np.concatenate(parts["face"]),
        label=np.concatenate(parts["label"]), subject=np.concatenate(parts["subject"]),
        clip=np.concatenate(parts["clip"]), classes=classes, image_size=image_size,
        meta={"source": "segment store pseudo-labels", "store": str(store.root), "window": window, "stride": stride,
              "min_clip_s": min_clip_s, "clips": used},
    )
    return data, summary
