"""Skeleton layouts: COCO-WholeBody 133 indices, the body-hand subsets, parent trees, flip pairs.

Index facts follow mmpose's ``coco_wholebody.py`` (see docs/hardware.md, "COCO-WholeBody 133 layout").
"Left" always means the subject's left.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NUM_WHOLEBODY = 133

# COCO-17 body names (indices 0..16).
BODY17_NAMES = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle",
)
FEET_NAMES = ("left_big_toe", "left_small_toe", "left_heel", "right_big_toe", "right_small_toe", "right_heel")
HAND21_NAMES = (
    "wrist",
    "thumb1", "thumb2", "thumb3", "thumb4",
    "index1", "index2", "index3", "index4",
    "middle1", "middle2", "middle3", "middle4",
    "ring1", "ring2", "ring3", "ring4",
    "pinky1", "pinky2", "pinky3", "pinky4",
)

BODY = slice(0, 17)
FEET = slice(17, 23)
FACE = slice(23, 91)
LEFT_HAND = slice(91, 112)
RIGHT_HAND = slice(112, 133)
FACE_OFFSET = 23
LEFT_HAND_OFFSET = 91
RIGHT_HAND_OFFSET = 112

# Useful single points (133 indices).
NOSE, LEFT_EYE, RIGHT_EYE, LEFT_EAR, RIGHT_EAR = 0, 1, 2, 3, 4
LEFT_SHOULDER, RIGHT_SHOULDER, LEFT_ELBOW, RIGHT_ELBOW, LEFT_WRIST, RIGHT_WRIST = 5, 6, 7, 8, 9, 10
LEFT_HIP, RIGHT_HIP = 11, 12
FACE_NOSE_TIP = FACE_OFFSET + 30
FACE_CHIN = FACE_OFFSET + 8
FACE_RIGHT_EYE_OUTER = FACE_OFFSET + 36   # subject's right eye, outer corner
FACE_LEFT_EYE_OUTER = FACE_OFFSET + 45
FACE_MOUTH_RIGHT = FACE_OFFSET + 48
FACE_MOUTH_LEFT = FACE_OFFSET + 54

WHOLEBODY_NAMES: tuple[str, ...] = (
    BODY17_NAMES
    + FEET_NAMES
    + tuple(f"face_{k}" for k in range(68))
    + tuple(f"left_hand_{n}" for n in HAND21_NAMES)
    + tuple(f"right_hand_{n}" for n in HAND21_NAMES)
)

# Hand tree (MediaPipe order == COCO-WholeBody hand order), parent of each of the 21 joints.
HAND21_PARENTS = (-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19)

# Upper body (11 joints, 0..10): root nose; eyes->nose, ears->eyes, shoulders->nose,
# elbows->shoulders, wrists->elbows (pyskl's coco tree restricted to 0..10).
BODY11_PARENTS = (-1, 0, 0, 1, 2, 0, 0, 5, 6, 7, 8)
# Full COCO-17 (NTU-style setting): hips hang from the nose as in pyskl's coco bone definition.
BODY17_PARENTS = (-1, 0, 0, 1, 2, 0, 0, 5, 6, 7, 8, 0, 0, 11, 12, 13, 14)

BODY17_FLIP = ((1, 2), (3, 4), (5, 6), (7, 8), (9, 10), (11, 12), (13, 14), (15, 16))
FEET_FLIP = ((17, 20), (18, 21), (19, 22))
_FACE_FLIP_LOCAL = (
    (0, 16), (1, 15), (2, 14), (3, 13), (4, 12), (5, 11), (6, 10), (7, 9),
    (17, 26), (18, 25), (19, 24), (20, 23), (21, 22),
    (31, 35), (32, 34),
    (36, 45), (37, 44), (38, 43), (39, 42), (40, 47), (41, 46),
    (48, 54), (49, 53), (50, 52), (55, 59), (56, 58),
    (60, 64), (61, 63), (65, 67),
)
FACE_FLIP = tuple((a + FACE_OFFSET, b + FACE_OFFSET) for a, b in _FACE_FLIP_LOCAL)
HAND_FLIP = tuple((LEFT_HAND_OFFSET + i, RIGHT_HAND_OFFSET + i) for i in range(21))
WHOLEBODY_FLIP = BODY17_FLIP + FEET_FLIP + FACE_FLIP + HAND_FLIP


def _flip_permutation(n: int, pairs: tuple[tuple[int, int], ...]) -> np.ndarray:
    perm = np.arange(n)
    for a, b in pairs:
        perm[a], perm[b] = b, a
    return perm


WHOLEBODY_FLIP_PERM = _flip_permutation(NUM_WHOLEBODY, WHOLEBODY_FLIP)


@dataclass(frozen=True)
class PartLayout:
    """One stream of the recognizer: which 133-indices it reads, its parent tree and flip pairs."""

    name: str
    indices: tuple[int, ...]          # COCO-WholeBody indices, in stream order
    parents: tuple[int, ...]          # parent of each stream joint (stream indices), -1 for roots
    flip_pairs: tuple[tuple[int, int], ...]  # stream-index pairs swapped by a horizontal flip

    @property
    def num_joints(self) -> int:
        return len(self.indices)

    @property
    def flip_perm(self) -> np.ndarray:
        return _flip_permutation(self.num_joints, self.flip_pairs)

    def edges(self) -> list[tuple[int, int]]:
        """Inward (child, parent) edges of the tree."""
        return [(j, p) for j, p in enumerate(self.parents) if p >= 0]


@dataclass(frozen=True)
class BodyHandLayout:
    """A body stream plus a 42-joint two-hand stream (left 0..20, right 21..41)."""

    name: str
    body: PartLayout
    hands: PartLayout


_HANDS42 = PartLayout(
    name="hands42",
    indices=tuple(range(LEFT_HAND_OFFSET, LEFT_HAND_OFFSET + 21)) + tuple(range(RIGHT_HAND_OFFSET, RIGHT_HAND_OFFSET + 21)),
    parents=HAND21_PARENTS + tuple(p + 21 if p >= 0 else -1 for p in HAND21_PARENTS),
    flip_pairs=tuple((i, i + 21) for i in range(21)),
)

HRI_LAYOUT = BodyHandLayout(
    name="hri53",
    body=PartLayout("body11", tuple(range(11)), BODY11_PARENTS, BODY17_FLIP[:5]),
    hands=_HANDS42,
)
NTU_LAYOUT = BodyHandLayout(
    name="ntu59",
    body=PartLayout("body17", tuple(range(17)), BODY17_PARENTS, BODY17_FLIP),
    hands=_HANDS42,
)
LAYOUTS: dict[str, BodyHandLayout] = {HRI_LAYOUT.name: HRI_LAYOUT, NTU_LAYOUT.name: NTU_LAYOUT}


def get_layout(name: str) -> BodyHandLayout:
    """Look up a layout by name, with a clear error for unknown names."""
    try:
        return LAYOUTS[name]
    except KeyError:
        raise ValueError(f"unknown skeleton layout {name!r}; known: {sorted(LAYOUTS)}") from None


def split_wholebody(keypoints: np.ndarray, layout: BodyHandLayout = HRI_LAYOUT) -> tuple[np.ndarray, np.ndarray]:
    """Select (..., 133, C) keypoints into the layout's body (..., Jb, C) and hands (..., 42, C)."""
    if keypoints.shape[-2] != NUM_WHOLEBODY:
        raise ValueError(f"expected 133 whole-body keypoints on axis -2, got shape {keypoints.shape}")
    return keypoints[..., list(layout.body.indices), :], keypoints[..., list(layout.hands.indices), :]
