"""The ``sg-recording/1`` file: one participant performing one take, as 3D whole-body keypoints.

Layout of the ``.npz`` (docs/architecture.md, "Recording (`sg-recording/1`)"):

- ``format``: the string ``"sg-recording/1"``;
- ``joints`` float32 ``(T, 133, 3)``: COCO-WholeBody keypoints in metres, participant frame
  (origin on the floor between the feet at frame 0, +x facing, +y the participant's left, +z up);
- ``fps`` float in [10, 240]; ``label`` a class of ``sg.core.types.ALL_CLASSES`` or ``"unlabeled"``;
- ``participant`` str; ``phases`` float32 ``(P, 2)`` stroke start/end seconds;
- ``meta`` a JSON object string (generator, seed, stature_m, handedness, appearance, ...).

Files are written atomically and byte for byte reproducibly (fixed zip timestamps), so the same
recording always gives the same file.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sg.core import skeleton as sk
from sg.core.io import atomic_output, read_npz_member
from sg.core.types import ALL_CLASSES

FORMAT = "sg-recording/1"
UNLABELED = "unlabeled"
LABELS: tuple[str, ...] = ALL_CLASSES + (UNLABELED,)
FPS_RANGE = (10.0, 240.0)
APPEARANCE_KEYS = ("skin", "shirt", "trousers", "hair")
REQUIRED_KEYS = ("format", "joints", "fps", "label", "participant", "phases", "meta")

# Rigid segments whose length a correct conversion keeps (nearly) constant: limbs, shoulder and
# hip breadth, and every hand bone. The face is not checked: lifted face points may deform.
_LIMB_BONES = (
    (sk.LEFT_SHOULDER, sk.LEFT_ELBOW), (sk.LEFT_ELBOW, sk.LEFT_WRIST),
    (sk.RIGHT_SHOULDER, sk.RIGHT_ELBOW), (sk.RIGHT_ELBOW, sk.RIGHT_WRIST),
    (sk.LEFT_SHOULDER, sk.RIGHT_SHOULDER), (sk.LEFT_HIP, sk.RIGHT_HIP),
    (11, 13), (13, 15), (12, 14), (14, 16),
)
_HAND_BONES = tuple(
    (offset + p, offset + j)
    for offset in (sk.LEFT_HAND_OFFSET, sk.RIGHT_HAND_OFFSET)
    for j, p in enumerate(sk.HAND21_PARENTS) if p >= 0
)
CHECKED_BONES: tuple[tuple[int, int], ...] = _LIMB_BONES + _HAND_BONES
# A bone may change by at most max(abs, rel * median length) from one frame to the next.
BONE_JUMP_ABS_M = 0.03
BONE_JUMP_REL = 0.2


class RecordingError(ValueError):
    """A recording file or object does not follow ``sg-recording/1``."""


@dataclass(frozen=True)
class Recording:
    """One take of one participant: 3D keypoints over time, with label, stroke phases and meta."""

    joints: np.ndarray              # (T, 133, 3) float32 metres, participant frame
    fps: float
    label: str                      # a class of ALL_CLASSES or "unlabeled"
    participant: str
    phases: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float32))  # (P, 2) s
    meta: dict = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        """Number of frames T."""
        return int(self.joints.shape[0])

    @property
    def duration(self) -> float:
        """Length in seconds (T / fps)."""
        return self.num_frames / float(self.fps)

    @property
    def times(self) -> np.ndarray:
        """(T,) time of each frame in seconds, starting at 0."""
        return np.arange(self.num_frames, dtype=np.float64) / float(self.fps)

    def in_phase(self, t: np.ndarray | float) -> np.ndarray:
        """Whether each time lies inside a stroke phase."""
        t = np.asarray(t, dtype=np.float64)
        inside = np.zeros(t.shape, dtype=bool)
        for start, end in self.phases:
            inside |= (t >= start) & (t <= end)
        return inside


def _fail(source: str, fieldname: str, message: str) -> RecordingError:
    return RecordingError(f"{source}: field '{fieldname}': {message}")


def _check_appearance(appearance: object, source: str) -> None:
    if not isinstance(appearance, dict):
        raise _fail(source, "meta.appearance", f"must be an object, got {type(appearance).__name__}")
    for key in APPEARANCE_KEYS:
        colour = appearance.get(key)
        if colour is None:
            raise _fail(source, f"meta.appearance.{key}", "missing")
        try:
            rgb = np.asarray(colour, dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            raise _fail(source, f"meta.appearance.{key}", f"not a colour: {colour!r}") from None
        if rgb.shape != (3,) or not np.all(np.isfinite(rgb)) or rgb.min() < 0.0 or rgb.max() > 1.0:
            raise _fail(source, f"meta.appearance.{key}", f"must be 3 floats in [0, 1], got {colour!r}")


def bone_lengths(joints: np.ndarray, bones: tuple[tuple[int, int], ...] = CHECKED_BONES) -> np.ndarray:
    """(T, B) lengths of the given bones over time."""
    idx = np.asarray(bones)
    return np.linalg.norm(joints[:, idx[:, 1]] - joints[:, idx[:, 0]], axis=-1)


def validate_recording(rec: Recording, source: str = "<recording>") -> None:
    """Raise RecordingError naming ``source`` and the field if ``rec`` breaks ``sg-recording/1``."""
    joints = rec.joints
    if not isinstance(joints, np.ndarray):
        raise _fail(source, "joints", f"must be a numpy array, got {type(joints).__name__}")
    if joints.dtype != np.float32:
        raise _fail(source, "joints", f"dtype must be float32, got {joints.dtype}")
    if joints.ndim != 3 or joints.shape[1:] != (sk.NUM_WHOLEBODY, 3) or joints.shape[0] < 1:
        raise _fail(source, "joints", f"shape must be (T>=1, 133, 3), got {joints.shape}")
    if not np.all(np.isfinite(joints)):
        bad = np.argwhere(~np.isfinite(joints))[0]
        raise _fail(source, "joints", f"non-finite value at frame {bad[0]}, keypoint {bad[1]}")
    if isinstance(rec.fps, bool) or not isinstance(rec.fps, (int, float, np.floating, np.integer)):
        raise _fail(source, "fps", f"must be a number, got {rec.fps!r}")
    fps = float(rec.fps)
    if not (FPS_RANGE[0] <= fps <= FPS_RANGE[1]):
        raise _fail(source, "fps", f"must be in [{FPS_RANGE[0]:g}, {FPS_RANGE[1]:g}], got {fps!r}")
    if not isinstance(rec.label, str) or rec.label not in LABELS:
        raise _fail(source, "label", f"unknown label {rec.label!r}; known: {', '.join(LABELS)}")
    if not isinstance(rec.participant, str) or not rec.participant.strip():
        raise _fail(source, "participant", f"must be a non-empty string, got {rec.participant!r}")
    phases = rec.phases
    if not isinstance(phases, np.ndarray) or phases.dtype != np.float32:
        raise _fail(source, "phases", f"must be a float32 array, got {getattr(phases, 'dtype', type(phases))}")
    if phases.ndim != 2 or phases.shape[1] != 2:
        raise _fail(source, "phases", f"shape must be (P, 2), got {phases.shape}")
    if not np.all(np.isfinite(phases)):
        raise _fail(source, "phases", "non-finite value")
    duration = joints.shape[0] / fps
    for k, (start, end) in enumerate(phases):
        if not (0.0 <= start < end <= duration + 1.0 / fps):
            raise _fail(source, f"phases[{k}]", f"needs 0 <= start < end <= duration {duration:.3f} s, got ({start:.3f}, {end:.3f})")
    if not isinstance(rec.meta, dict):
        raise _fail(source, "meta", f"must be a JSON object, got {type(rec.meta).__name__}")
    if "appearance" in rec.meta:
        _check_appearance(rec.meta["appearance"], source)
    if joints.shape[0] > 1:
        lengths = bone_lengths(joints.astype(np.float64))
        tolerance = np.maximum(BONE_JUMP_ABS_M, BONE_JUMP_REL * np.median(lengths, axis=0))
        jumps = np.abs(np.diff(lengths, axis=0)) > tolerance
        if jumps.any():
            frame, bone = np.argwhere(jumps)[0]
            a, b = CHECKED_BONES[bone]
            raise _fail(
                source, "joints",
                f"bone {sk.WHOLEBODY_NAMES[a]}-{sk.WHOLEBODY_NAMES[b]} jumps from "
                f"{lengths[frame, bone]:.3f} m to {lengths[frame + 1, bone]:.3f} m between frames "
                f"{frame} and {frame + 1} (a broken conversion?)",
            )


def _npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, np.asarray(array, order="C"), allow_pickle=False)
    return buffer.getvalue()


def save_recording(path: str | os.PathLike, rec: Recording) -> Path:
    """Validate and write ``rec`` to ``path`` (.npz) atomically; same recording, same bytes."""
    path = Path(path)
    validate_recording(rec, source=str(path))
    arrays = {
        "format": np.array(FORMAT),
        "joints": rec.joints,
        "fps": np.array(float(rec.fps), dtype=np.float64),
        "label": np.array(rec.label),
        "participant": np.array(rec.participant),
        "phases": rec.phases,
        "meta": np.array(json.dumps(rec.meta, sort_keys=True)),
    }
    with atomic_output(path) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, array in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            archive.writestr(info, _npy_bytes(array))
    return path


def _scalar_str(data: dict[str, np.ndarray], key: str, source: str) -> str:
    value = data[key]
    if value.shape != () or value.dtype.kind != "U":
        raise _fail(source, key, f"must be a string, got dtype {value.dtype} shape {value.shape}")
    return str(value)


def _member(data: np.lib.npyio.NpzFile, key: str, source: str) -> np.ndarray:
    return read_npz_member(data, key, lambda field, problem: _fail(source, field, problem))

def load_recording(path: str | os.PathLike) -> Recording:
    """Read and validate an ``sg-recording/1`` file; raise RecordingError naming file and field."""
    source = str(path)
    try:
        data = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise RecordingError(f"{source}: no such file") from None
    except Exception as exc:  # zip and format errors of every kind: report them at the file level
        raise RecordingError(f"{source}: not a readable .npz file ({exc})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise RecordingError(f"{source}: not a readable .npz file (it holds a single .npy array)")
    with data:
        missing = [key for key in REQUIRED_KEYS if key not in data.files]
        if missing:
            raise _fail(source, missing[0], f"missing (required: {', '.join(REQUIRED_KEYS)})")
        arrays = {key: _member(data, key, source) for key in REQUIRED_KEYS}
    fmt = _scalar_str(arrays, "format", source)
    if fmt != FORMAT:
        raise _fail(source, "format", f"expected {FORMAT!r}, got {fmt!r}")
    fps_array = arrays["fps"]
    if fps_array.shape != () or fps_array.dtype.kind not in "fiu":
        raise _fail(source, "fps", f"must be a number, got dtype {fps_array.dtype} shape {fps_array.shape}")
    meta_text = _scalar_str(arrays, "meta", source)
    try:
        meta = json.loads(meta_text)
    except (ValueError, RecursionError) as exc:  # bad JSON, integers of over 4300 digits, absurd nesting
        reason = exc if isinstance(exc, ValueError) else "nested too deeply"
        raise _fail(source, "meta", f"not valid JSON ({reason})") from None
    rec = Recording(
        joints=arrays["joints"],
        fps=float(fps_array),
        label=_scalar_str(arrays, "label", source),
        participant=_scalar_str(arrays, "participant", source),
        phases=arrays["phases"],
        meta=meta,
    )
    validate_recording(rec, source=source)
    return rec


def appearance(rec: Recording) -> dict[str, tuple[float, float, float]]:
    """The avatar colours of a recording, with neutral defaults for sources that give none."""
    defaults = {"skin": (0.80, 0.62, 0.50), "shirt": (0.30, 0.35, 0.45), "trousers": (0.20, 0.20, 0.22), "hair": (0.15, 0.10, 0.08)}
    given = rec.meta.get("appearance", {})
    return {key: tuple(float(c) for c in given.get(key, defaults[key])) for key in APPEARANCE_KEYS}

