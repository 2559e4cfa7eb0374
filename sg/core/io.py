"""Writing files so that a crash loses nothing: atomic, durable writes, JSON, and run folders.

A crash mid-write leaves the previous file (or none), never half of one; a finished write is on
the disk (file and folder fsynced) before the call returns.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

# Every temporary file of an atomic write has this in its name (stores sweep leftovers by it).
TMP_MARK = ".tmp-"

# mkstemp creates 0600 files; finished files get the permissions a plain open() would give.
_UMASK = os.umask(0)
os.umask(_UMASK)


def fsync_dir(path: str | os.PathLike) -> None:
    """Make a rename in folder ``path`` durable (a no-op where folders cannot be opened)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; it replaces ``path`` if the block succeeds, else it is removed.

    ``suffix`` lets writers that insist on an extension (``np.savez`` wants ``.npz``) keep it.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}{TMP_MARK}", suffix=suffix)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_UMASK)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_output(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8, newlines untranslated) to ``path`` atomically."""
    with atomic_output(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            f.write(text)


def _json_default(obj: Any):
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "item"):
        return obj.item()
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")


def _finite(obj: Any):
    """Non-finite floats become None, so the JSON is standard."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def atomic_write_json(path: str | os.PathLike, data: Any, sort_keys: bool = False) -> None:
    """Write ``data`` as indented standard JSON (NaN and inf as null), atomically."""
    text = json.dumps(_finite(data), indent=2, default=_json_default, allow_nan=False, sort_keys=sort_keys)
    atomic_write_text(path, text + "\n")


def new_run_folder(root: str | os.PathLike, name: str, now: datetime | None = None) -> Path:
    """Create and return ``<root>/<name>-<UTC %Y%m%d-%H%M%S>[-k]/`` (``-k`` when that second is taken)."""
    stamp = (now or datetime.now(timezone.utc)).strftime("%Y%m%d-%H%M%S")
    root = Path(root)
    path = root / f"{name}-{stamp}"
    k = 1
    while True:
        try:
            path.mkdir(parents=True)
            return path
        except FileExistsError:
            path = root / f"{name}-{stamp}-{k}"
            k += 1


def read_npz_member(npz, name: str, fail: Callable[[str, str], Exception]) -> np.ndarray:
    """Member ``name`` of an open ``.npz``, or ``fail(field, problem)`` raised when numpy cannot read it as an array.

    Object arrays (they would need pickle), truncated or corrupt members and impossible shapes all
    become one error of that field; numpy hands back raw bytes for a member that is not ``.npy``.
    """
    try:
        value = npz[name]
    except Exception as exc:  # noqa: BLE001  (every way a member can be unreadable names the member)
        raise fail(name, f"cannot be read ({exc})") from None
    if not isinstance(value, np.ndarray):
        raise fail(name, "is not a .npy array")
    return value
