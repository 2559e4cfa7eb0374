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


class MotionImportError(ValueError):
    """An input motion file cannot be converted; the message names the file and the field or line."""
