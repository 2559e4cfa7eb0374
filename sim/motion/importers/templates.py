"""Rigid templates for keypoints a source does not measure: the face, a relaxed hand, the foot points.

Each template is the generator's own geometry (``sim.motion.face``, ``sim.motion.hand``, the foot
points of ``sim.motion.human``), so an imported person and a generated one carry the same shapes:

- face: the 68-point 300-W template plus nose, eyes and ears in the head frame (x forward, y the
  person's left, z up, origin the head pivot at the top of the neck), scaled by stature / 1.75 m;
- hand: the ``relaxed`` hand shape, hand length 0.108 x stature, breadth 0.45 x length, in the
  hand frame (u wrist to knuckles, v thumb side, w out of the palm);
- feet: big toe, small toe and heel rigid on the ankle (foot length 0.152 x stature).

Nothing here moves: a template is carried rigidly by one frame (a rig joint, or a frame built
from measured points), so no motion is invented.
"""

from __future__ import annotations

import numpy as np

from sg.core import skeleton as sk
from sim.motion import face
from sim.motion.hand import SHAPES, hand_points

HEAD_PIVOT_FRACTION = 0.873      # head pivot height / stature (sim.motion.human.Body)
HAND_LENGTH_FRACTION = 0.108
HAND_BREADTH_RATIO = 0.45
FOOT_LENGTH_FRACTION = 0.152
FACE_TEMPLATE = "sim.motion.face head_points (300-W 68 + nose, eyes, ears), scaled by stature/1.75 m"
HAND_TEMPLATE = "sim.motion.hand 'relaxed' shape, hand length 0.108 x stature"
FOOT_TEMPLATE = "sim.motion.human foot points (big toe, small toe, heel), foot length 0.152 x stature"


def unit(v: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
    """Normalise the last axis; near-zero vectors become ``fallback`` (default +x)."""
    v = np.asarray(v, np.float64)
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    fb = np.broadcast_to(np.array([1.0, 0.0, 0.0]) if fallback is None else fallback, v.shape)
    return np.where(norm > 1e-9, v / np.maximum(norm, 1e-12), fb)


def body_axes(left: np.ndarray) -> np.ndarray:
    """(..., 3, 3) frame with columns (forward, left, up) from a left-pointing vector, z up."""
    up = np.broadcast_to(np.array([0.0, 0.0, 1.0]), np.shape(left))
    forward = unit(np.cross(left, up))
    return np.stack([forward, np.cross(up, forward), up], axis=-1)


def face_points(scale: float) -> np.ndarray:
    """(73, 3) head-frame points: nose, left eye, right eye, left ear, right ear, then face 0..67."""
    return face.head_points(scale)


def face_points_fitted(left_eye: np.ndarray, right_eye: np.ndarray) -> np.ndarray:
    """(73, 3) head-frame points scaled and shifted so the template's eye centres land on the given eyes."""
    template = face.head_points(1.0)
    span = np.linalg.norm(template[1] - template[2])
    scale = float(np.linalg.norm(np.asarray(left_eye) - np.asarray(right_eye))) / span
    shift = 0.5 * (np.asarray(left_eye) + np.asarray(right_eye)) - scale * 0.5 * (template[1] + template[2])
    return scale * template + shift


def hand_local(stature: float) -> np.ndarray:
    """(21, 3) relaxed hand in the hand frame (u, v, w), wrist at the origin."""
    length = HAND_LENGTH_FRACTION * stature
    return hand_points(length, HAND_BREADTH_RATIO * length, SHAPES["relaxed"])[0]


def hand_axes(side: str, along: np.ndarray, normal_hint: np.ndarray) -> np.ndarray:
    """(..., 3, 3) hand frame, columns (knuckle direction, thumb side, palm normal), as sim.motion.human builds it."""
    along = unit(along, np.array([0.0, 0.0, -1.0]))
    normal = normal_hint - np.sum(normal_hint * along, -1, keepdims=True) * along
    normal = unit(normal, unit(np.cross(along, np.array([0.0, 0.0, 1.0]))))
    thumb = np.cross(along, normal) if side == "right" else np.cross(normal, along)
    return np.stack([along, thumb, normal], axis=-1)


def palm_hint(side: str, along: np.ndarray, left: np.ndarray) -> np.ndarray:
    """A palm normal for a hand without fingers: palm down, or toward the body when the arm hangs or rises."""
    along = unit(along)
    down = np.broadcast_to(np.array([0.0, 0.0, -1.0]), along.shape)
    inward = unit(left) * (-1.0 if side == "left" else 1.0)
    vertical = np.abs(along[..., 2:3]) > 0.8
    return np.where(vertical, inward, down)


def relaxed_hand_on_forearm(points: np.ndarray, side: str, stature: float, left: np.ndarray) -> np.ndarray:
    """(T, 21, 3) relaxed hand continuing the forearm of (T, 133, 3) keypoints, palm down or toward the body."""
    wrist = points[:, sk.LEFT_WRIST if side == "left" else sk.RIGHT_WRIST]
    elbow = points[:, sk.LEFT_ELBOW if side == "left" else sk.RIGHT_ELBOW]
    along = unit(wrist - elbow)
    rot = hand_axes(side, along, palm_hint(side, along, left))
    return wrist[:, None] + np.einsum("tij,kj->tki", rot, hand_local(stature))


def foot_local(side: str, stature: float, ankle_height: float) -> np.ndarray:
    """(3, 3) big toe, small toe, heel relative to the ankle in the body frame (x forward, y left, z up)."""
    sign = 1.0 if side == "left" else -1.0
    s = FOOT_LENGTH_FRACTION * stature / 0.266
    drop = -ankle_height + 0.008
    return np.array([[0.205 * s, -sign * 0.020 * s, drop], [0.170 * s, sign * 0.035 * s, drop],
                     [-0.055 * s, 0.0, drop]])
