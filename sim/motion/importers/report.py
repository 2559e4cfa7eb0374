"""The import report (JSON) and contact sheet (PNG) written next to each imported recording.

The report says where the recording came from and how it was converted (rig, units, up axis,
fps, frames dropped or interpolated, keypoints synthesized), and measures it: per checked bone
(``sim.motion.recording.CHECKED_BONES``) the median length, the coefficient of variation and the
largest frame-to-frame change, and whether ``validate_recording`` accepts it.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import cv2
import numpy as np

from sg.core import skeleton as sk
from sg.core.io import atomic_write_bytes, atomic_write_json
from sim.motion.recording import CHECKED_BONES, Recording, RecordingError, bone_lengths, validate_recording

REPORT_FORMAT = "sg-import-report/1"
SHEET_FRAMES = 4


def bone_stability(joints: np.ndarray) -> dict[str, dict[str, float]]:
    """Per checked bone: median length (m), coefficient of variation, max frame-to-frame change (m)."""
    lengths = bone_lengths(np.asarray(joints, np.float64))
    out = {}
    for b, (a, c) in enumerate(CHECKED_BONES):
        column = lengths[:, b]
        median = float(np.median(column))
        cv = float(np.std(column) / median) if median > 1e-9 else float("inf")
        jump = float(np.max(np.abs(np.diff(column)))) if len(column) > 1 else 0.0
        out[f"{sk.WHOLEBODY_NAMES[a]}-{sk.WHOLEBODY_NAMES[c]}"] = {
            "median_m": round(median, 5), "cv": round(cv, 6), "max_jump_m": round(jump, 5)}
    return out


def validation(rec: Recording, source: str) -> dict:
    """``{"passed": True}`` or ``{"passed": False, "error": message}`` from validate_recording."""
    try:
        validate_recording(rec, source=source)
    except RecordingError as exc:
        return {"passed": False, "error": str(exc)}
    return {"passed": True}


def build_report(rec: Recording, info: dict, source: str, output: str) -> dict:
    """The report of one import: provenance, what was done, bone-length stability, validation."""
    stability = bone_stability(rec.joints)
    worst_cv = max(stability.items(), key=lambda kv: kv[1]["cv"])
    worst_jump = max(stability.items(), key=lambda kv: kv[1]["max_jump_m"])
    return {
        "format": REPORT_FORMAT, "source": source, "output": output, "label": rec.label,
        "participant": rec.participant, "phases_s": [[round(float(a), 4), round(float(b), 4)] for a, b in rec.phases],
        "duration_s": round(rec.duration, 4), **info,
        "bone_lengths": stability,
        "bone_summary": {"max_cv": {"bone": worst_cv[0], "cv": worst_cv[1]["cv"]},
                         "max_jump": {"bone": worst_jump[0], "m": worst_jump[1]["max_jump_m"]}},
        "validate_recording": validation(rec, output),
    }


def write_report(path: str | os.PathLike, report: dict) -> Path:
    """Write the report JSON atomically."""
    atomic_write_json(path, report, sort_keys=True)
    return Path(path)


def contact_sheet(rec: Recording, frames: int = SHEET_FRAMES) -> np.ndarray:
    """BGR image: a few evenly spaced frames, each from the front and the side (sim.motion.sheet's drawing)."""
    from sim.motion.sheet import HEADER_H, VIEW_H, VIEW_W, draw_take

    picks = np.unique(np.linspace(0, rec.num_frames - 1, frames).round().astype(int))
    width = len(picks) * 2 * VIEW_W
    sheet = np.full((HEADER_H + VIEW_H, width, 3), 255, np.uint8)
    title = f"{rec.participant}  {rec.label}  {rec.num_frames} frames @ {rec.fps:g} fps  ({rec.meta.get('source', '')})"
    cv2.putText(sheet, title, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    half = 0.25 / rec.fps
    for c, frame in enumerate(picks):
        t = frame / rec.fps
        # draw_take draws the middle of the first phase: a phase around this frame selects it.
        view = dataclasses.replace(rec, phases=np.array([[t - half, t + half]], np.float32))
        x = c * 2 * VIEW_W
        sheet[HEADER_H:, x:x + 2 * VIEW_W] = draw_take(view)
        cv2.putText(sheet, f"t = {t:.2f} s", (x + 8, HEADER_H + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (60, 60, 60), 1,
                    cv2.LINE_AA)
    return sheet


def write_sheet(path: str | os.PathLike, rec: Recording) -> Path:
    """Write the contact sheet PNG atomically."""
    ok, encoded = cv2.imencode(".png", contact_sheet(rec))
    if not ok:
        raise ValueError(f"{path}: PNG encoding failed")
    atomic_write_bytes(path, encoded.tobytes())
    return Path(path)
