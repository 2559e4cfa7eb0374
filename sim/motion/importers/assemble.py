"""From imported keypoints to a ``Recording``: label and phase checks, the stroke-phase rule, the meta."""

from __future__ import annotations

import numpy as np

from sim.motion.importers import MotionImportError
from sim.motion.recording import LABELS, Recording

NO_STROKE_LABELS = ("idle", "unlabeled")
PHASE_RULE = ("without --phases a gesture label gets one stroke phase over the whole clip, and idle or unlabeled "
              "get none")


def parse_phases(text: str) -> tuple[float, float]:
    """``"1.2:2.5"`` -> (1.2, 2.5); raise ValueError with a usable message."""
    start, sep, end = text.partition(":")
    try:
        if not sep:
            raise ValueError
        pair = (float(start), float(end))
    except ValueError:
        raise ValueError(f"--phases {text!r}: expected START:END in seconds, e.g. 1.2:2.5") from None
    if not (0.0 <= pair[0] < pair[1]):
        raise ValueError(f"--phases {text!r}: needs 0 <= START < END")
    return pair


def stroke_phases(label: str, num_frames: int, fps: float, phases: list[tuple[float, float]] | None,
                  source: str) -> np.ndarray:
    """(P, 2) float32 phases: the given ones (checked against the clip), else the rule of PHASE_RULE."""
    duration = num_frames / fps
    if phases:
        for start, end in phases:
            if end > duration + 1.0 / fps:
                raise MotionImportError(f"{source}: field 'phases': {start:g}:{end:g} ends after the clip "
                                        f"({duration:.3f} s at {fps:g} fps)")
        return np.asarray(phases, np.float32).reshape(-1, 2)
    if label in NO_STROKE_LABELS:
        return np.zeros((0, 2), np.float32)
    return np.array([[0.0, duration]], np.float32)


def make_recording(joints: np.ndarray, fps: float, label: str, participant: str, meta: dict,
                   phases: list[tuple[float, float]] | None, source: str) -> Recording:
    """A Recording (not yet validated; save_recording validates) from participant-frame keypoints."""
    if label not in LABELS:
        raise MotionImportError(f"{source}: field 'label': unknown label {label!r}; known: {', '.join(LABELS)}")
    if not participant or not participant.strip():
        raise MotionImportError(f"{source}: field 'participant': must be a non-empty string")
    joints = np.ascontiguousarray(joints, dtype=np.float32)
    return Recording(joints=joints, fps=float(fps), label=label, participant=participant,
                     phases=stroke_phases(label, joints.shape[0], fps, phases, source), meta=meta)


def estimate_stature(joints: np.ndarray) -> float:
    """Stature (m) of participant-frame keypoints from the median ear height (the generator's proportions)."""
    from sim.motion import face
    from sim.motion.importers.templates import HEAD_PIVOT_FRACTION

    ear_fraction = HEAD_PIVOT_FRACTION + face.LEFT_EAR[2] / face.REFERENCE_STATURE_M
    ears = 0.5 * (joints[:, 3] + joints[:, 4])
    return float(np.median(ears[:, 2])) / ear_fraction


# What of the import info goes into the recording's meta (the rest stays in the report).
META_KEYS = ("source_format", "rig", "units", "up", "mirrored_source", "source_fps", "stature_m", "hands", "face",
             "hand_template", "foot_template", "keypoints_synthesized", "smoothing", "frames_dropped",
             "frames_interpolated", "filled_parts")


def recording_meta(source_name: str, info: dict) -> dict:
    """The recording's meta: generator, source file name (not its path), and how it was converted."""
    meta = {"generator": "sim.motion.importers", "source": source_name, "handedness": "unknown"}
    meta.update({k: info[k] for k in META_KEYS if k in info})
    return meta
