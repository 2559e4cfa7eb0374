"""Importers: other people's recorded motion (BVH, COCO-WholeBody or MediaPipe JSON) to ``sg-recording/1``.

- ``bvh``: BVH parser and forward kinematics from the file's own hierarchy;
- ``rigs``: joint maps (``rigs/*.toml``) from a rig's joint names to COCO-WholeBody keypoints;
- ``templates``: rigid face, relaxed-hand and foot templates for points a rig does not have;
- ``frame``: units, up axis, facing and floor to the participant frame; resampling and smoothing;
- ``keypoints``: COCO-WholeBody and MediaPipe Holistic JSON sequences, with gap handling;
- ``assemble``: the Recording from imported keypoints (label, stroke-phase rule, meta);
- ``report``: the import report (JSON) and contact sheet (PNG) written next to each recording;
- ``cli``: ``python -m sim.motion import``; ``video``: a video clip through MediaPipe Holistic.

The formats and the TOML schema: docs/importing.md.
"""

from __future__ import annotations

import os
from pathlib import Path


class MotionImportError(ValueError):
    """An input motion file cannot be converted; the message names the file and the field or line."""


def read_input(path: str | os.PathLike, what: str = "file", errors: str = "strict") -> str:
    """The UTF-8 text of an input file, or a MotionImportError naming it (missing or unreadable)."""
    try:
        return Path(path).read_text(encoding="utf-8", errors=errors)
    except FileNotFoundError:
        raise MotionImportError(f"{path}: no such {what}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MotionImportError(f"{path}: cannot read ({exc})") from None
