"""The ``sg-windows/1`` window dataset: what the perception stack saw, cut into fixed windows.

A dataset holds N windows of T frames for one skeleton layout: ``body`` (N, T, Jb, 3) and
``hands`` (N, T, 42, 3) as (x, y, confidence) in pixels, ``face`` (N, T, 3) as (yaw, pitch,
confidence), an integer ``label`` per window indexing ``classes``, and the ``subject`` and
``clip`` (take) each window came from. Files are ``.npz`` without pickled objects.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from sg.core.io import atomic_output, read_npz_member

FORMAT = "sg-windows/1"
NUM_HAND_JOINTS = 42


class WindowDatasetError(ValueError):
    """A window dataset file or array is malformed; the message names the file and the field."""


def _fail(source: str, field_name: str, problem: str) -> WindowDatasetError:
    return WindowDatasetError(f"{source}: field {field_name!r}: {problem}")


def _check_points(source: str, name: str, arr: np.ndarray, ndim: int, last: int) -> None:
    if arr.ndim != ndim or arr.shape[-1] != last:
        raise _fail(source, name, f"expected {ndim} dimensions ending in {last}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0].tolist()
        raise _fail(source, name, f"contains NaN or infinite values (first at index {bad})")
    conf = arr[..., -1]
    if conf.size and (conf.min() < 0.0 or conf.max() > 1.0):
        raise _fail(source, name, f"confidence outside [0, 1] (min {conf.min():.3g}, max {conf.max():.3g})")


def _member(source: str, npz: np.lib.npyio.NpzFile, name: str) -> np.ndarray:
    return read_npz_member(npz, name, lambda field, problem: _fail(source, field, problem))

@dataclass(frozen=True)
class WindowDataset:
    """N skeleton windows with labels, subjects and clip ids (contract A of the design)."""

    body: np.ndarray        # (N, T, Jb, 3) float32 pixels x, y, conf
    hands: np.ndarray       # (N, T, 42, 3) float32
    face: np.ndarray        # (N, T, 3) float32 yaw, pitch, conf
    label: np.ndarray       # (N,) int64 index into classes
    subject: np.ndarray     # (N,) str
    clip: np.ndarray        # (N,) str
    classes: tuple[str, ...]
    image_size: tuple[int, int] = (640, 480)  # (width, height)
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "body", np.asarray(self.body, np.float32))
        object.__setattr__(self, "hands", np.asarray(self.hands, np.float32))
        object.__setattr__(self, "face", np.asarray(self.face, np.float32))
        object.__setattr__(self, "label", np.asarray(self.label, np.int64))
        object.__setattr__(self, "subject", np.asarray(self.subject, dtype=str))
        object.__setattr__(self, "clip", np.asarray(self.clip, dtype=str))
        object.__setattr__(self, "classes", tuple(str(c) for c in self.classes))
        object.__setattr__(self, "image_size", (int(self.image_size[0]), int(self.image_size[1])))
        self.validate()

    def validate(self, source: str = "<WindowDataset>") -> None:
        """Check shapes, finiteness, confidence range and labels; raise ``WindowDatasetError``."""
        _check_points(source, "body", self.body, 4, 3)
        _check_points(source, "hands", self.hands, 4, 3)
        _check_points(source, "face", self.face, 3, 3)
        n, t = self.body.shape[:2]
        if self.hands.shape[:2] != (n, t) or self.hands.shape[2] != NUM_HAND_JOINTS:
            raise _fail(source, "hands", f"expected shape ({n}, {t}, {NUM_HAND_JOINTS}, 3), got {self.hands.shape}")
        if self.face.shape[:2] != (n, t):
            raise _fail(source, "face", f"expected shape ({n}, {t}, 3), got {self.face.shape}")
        for name in ("label", "subject", "clip"):
            arr = getattr(self, name)
            if arr.shape != (n,):
                raise _fail(source, name, f"expected shape ({n},), got {arr.shape}")
        if not self.classes or len(set(self.classes)) != len(self.classes):
            raise _fail(source, "classes", f"must be a non-empty list of distinct names, got {list(self.classes)}")
        if n and (self.label.min() < 0 or self.label.max() >= len(self.classes)):
            raise _fail(source, "label", f"values must lie in [0, {len(self.classes) - 1}], got [{self.label.min()}, {self.label.max()}]")
        if min(self.image_size) <= 0:
            raise _fail(source, "image_size", f"must be positive (width, height), got {self.image_size}")

    def __len__(self) -> int:
        return int(self.body.shape[0])

    @property
    def window(self) -> int:
        """Frames per window (T)."""
        return int(self.body.shape[1])

    def subset(self, mask: np.ndarray | Sequence[int]) -> "WindowDataset":
        """The windows selected by a boolean mask or an index array."""
        idx = np.asarray(mask)
        if idx.dtype == bool and idx.shape != (len(self),):
            raise WindowDatasetError(f"subset: boolean mask must have shape ({len(self)},), got {idx.shape}")
        return WindowDataset(self.body[idx], self.hands[idx], self.face[idx], self.label[idx], self.subject[idx],
                             self.clip[idx], self.classes, self.image_size, dict(self.meta))

    @staticmethod
    def concat(datasets: Sequence["WindowDataset"]) -> "WindowDataset":
        """Join datasets that share classes, window length, body joints and image size."""
        if not datasets:
            raise WindowDatasetError("concat: need at least one dataset")
        first = datasets[0]
        for i, d in enumerate(datasets[1:], 1):
            if d.classes != first.classes:
                raise WindowDatasetError(f"concat: dataset {i} field 'classes' {list(d.classes)} != {list(first.classes)}")
            if d.body.shape[1:] != first.body.shape[1:]:
                raise WindowDatasetError(f"concat: dataset {i} field 'body' shape {d.body.shape[1:]} != {first.body.shape[1:]}")
            if d.image_size != first.image_size:
                raise WindowDatasetError(f"concat: dataset {i} field 'image_size' {d.image_size} != {first.image_size}")
        cat = lambda name: np.concatenate([getattr(d, name) for d in datasets])  # noqa: E731
        meta = dict(first.meta)
        meta["concat_of"] = [d.meta for d in datasets]
        return WindowDataset(cat("body"), cat("hands"), cat("face"), cat("label"), cat("subject"), cat("clip"),
                             first.classes, first.image_size, meta)

    def save(self, path: str | os.PathLike) -> None:
        """Write an ``sg-windows/1`` .npz atomically (temp file in the same folder, then rename)."""
        with atomic_output(path, suffix=".tmp.npz") as tmp:
            np.savez_compressed(
                tmp, format=np.array(FORMAT), body=self.body, hands=self.hands, face=self.face, label=self.label,
                subject=self.subject, clip=self.clip, classes=np.array(self.classes, dtype=str),
                image_size=np.array(self.image_size, np.int64), meta=np.array(json.dumps(self.meta)),
            )

    @classmethod
    def load(cls, path: str | os.PathLike) -> "WindowDataset":
        """Read and validate an ``sg-windows/1`` file; raise ``WindowDatasetError`` naming file and field."""
        source = str(path)
        try:
            npz = np.load(path, allow_pickle=False)
        except FileNotFoundError:
            raise WindowDatasetError(f"{source}: file not found") from None
        except Exception as exc:  # zip/format errors from numpy: report them at the file level
            raise WindowDatasetError(f"{source}: not a readable .npz file ({exc})") from None
        if not isinstance(npz, np.lib.npyio.NpzFile):
            raise WindowDatasetError(f"{source}: not a readable .npz file (it holds a single .npy array)")
        with npz:
            fields = set(npz.files)
            required = {"format", "body", "hands", "face", "label", "subject", "clip", "classes", "image_size"}
            missing = sorted(required - fields)
            if missing:
                raise WindowDatasetError(f"{source}: missing field(s) {missing}")
            arrays = {k: _member(source, npz, k) for k in sorted(required | (fields & {"meta"}))}
        fmt = str(arrays["format"])
        if fmt != FORMAT:
            raise _fail(source, "format", f"expected {FORMAT!r}, got {fmt!r}")
        meta = {}
        if "meta" in arrays:
            if arrays["meta"].shape != () or arrays["meta"].dtype.kind != "U":
                raise _fail(source, "meta", f"expected a JSON string, got dtype {arrays['meta'].dtype} "
                                            f"shape {arrays['meta'].shape}")
            try:
                meta = json.loads(str(arrays["meta"]))
            except (ValueError, RecursionError) as exc:  # bad JSON, integers of over 4300 digits, absurd nesting
                reason = exc if isinstance(exc, ValueError) else "nested too deeply"
                raise _fail(source, "meta", f"not valid JSON ({reason})") from None
        for name in ("body", "hands", "face"):
            if not np.issubdtype(arrays[name].dtype, np.floating):
                raise _fail(source, name, f"expected a float array, got dtype {arrays[name].dtype}")
        if not np.issubdtype(arrays["label"].dtype, np.integer):
            raise _fail(source, "label", f"expected integers, got dtype {arrays['label'].dtype}")
        for name in ("subject", "clip", "classes"):
            if arrays[name].dtype.kind != "U":
                raise _fail(source, name, f"expected strings, got dtype {arrays[name].dtype}")
        size = arrays["image_size"].reshape(-1)
        if size.shape != (2,) or size.dtype.kind not in "iu":
            got = size.tolist() if size.size <= 4 else f"shape {arrays['image_size'].shape}"
            raise _fail(source, "image_size", f"expected (width, height) integers, got {got} (dtype {size.dtype})")
        try:
            return cls(arrays["body"], arrays["hands"], arrays["face"], arrays["label"], arrays["subject"],
                       arrays["clip"], tuple(arrays["classes"].reshape(-1).tolist()), (int(size[0]), int(size[1])),
                       meta if isinstance(meta, dict) else {"meta": meta})
        except WindowDatasetError as exc:
            raise WindowDatasetError(str(exc).replace("<WindowDataset>", source)) from None

    def sha256(self) -> str:
        """A content hash of the arrays and classes (stable across file compression)."""
        import hashlib

        h = hashlib.sha256()
        for arr in (self.body, self.hands, self.face, self.label):
            h.update(np.ascontiguousarray(arr).tobytes())
        for arr in (self.subject, self.clip):
            h.update("\x1f".join(arr.tolist()).encode())
        h.update("\x1f".join(self.classes).encode())
        return h.hexdigest()


def slice_windows(body_seq: np.ndarray, hands_seq: np.ndarray, face_seq: np.ndarray, T: int = 16,
                  stride: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cut (F, Jb, 3), (F, 42, 3), (F, 3) sequences into windows (n, T, ...) every ``stride`` frames.

    A sequence shorter than T yields zero windows; the last partial window is dropped.
    """
    if T < 1 or stride < 1:
        raise ValueError(f"slice_windows: T and stride must be >= 1, got T={T}, stride={stride}")
    f = body_seq.shape[0]
    if hands_seq.shape[0] != f or face_seq.shape[0] != f:
        raise ValueError(f"slice_windows: sequences differ in length: body {f}, hands {hands_seq.shape[0]}, face {face_seq.shape[0]}")
    starts = np.arange(0, f - T + 1, stride) if f >= T else np.zeros((0,), np.int64)
    idx = starts[:, None] + np.arange(T)[None, :]
    return (np.asarray(body_seq, np.float32)[idx], np.asarray(hands_seq, np.float32)[idx],
            np.asarray(face_seq, np.float32)[idx])
