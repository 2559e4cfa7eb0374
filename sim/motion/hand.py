"""The articulated hand: 21 MediaPipe-order joints from 20 finger angles, and named hand shapes.

Hand-local coordinates are (u, v, w): u from the wrist toward the middle knuckle, v toward the
thumb side, w out of the palm. Flexing a finger curls it toward +w. Every joint is produced by
a chain of rigid phalanges, so each bone keeps its length exactly.

The 20 angles (radians) per hand, in this order:
``thumb_spread, thumb_opp, thumb_mcp, thumb_ip`` then for index, middle, ring, pinky
``abd, mcp, pip, dip``.
"""

from __future__ import annotations

import numpy as np

NUM_FINGER_ANGLES = 20
FINGERS = ("index", "middle", "ring", "pinky")
FINGER_ANGLE_NAMES: tuple[str, ...] = ("thumb_spread", "thumb_opp", "thumb_mcp", "thumb_ip") + tuple(
    f"{finger}_{dof}" for finger in FINGERS for dof in ("abd", "mcp", "pip", "dip")
)
TIP = {"thumb": 4, "index": 8, "middle": 12, "ring": 16, "pinky": 20}

# Knuckle (MCP) positions as fractions of hand length (u) and hand breadth (v).
_MCP_U = np.array([0.44, 0.46, 0.44, 0.41])
_MCP_V = np.array([0.33, 0.11, -0.11, -0.31])
_REST_ABD = np.radians([6.0, 0.0, -5.0, -12.0])  # natural fan of the fingers
# Phalanx lengths (proximal, middle, distal) as fractions of hand length.
_PHALANX = np.array([
    [0.23, 0.14, 0.11],
    [0.25, 0.16, 0.13],
    [0.24, 0.15, 0.11],
    [0.19, 0.11, 0.10],
])
# Thumb: CMC position (u, v as above), metacarpal/proximal/distal lengths, rest direction.
_THUMB_CMC = (0.12, 0.30)
_THUMB_SEGMENTS = np.array([0.22, 0.16, 0.13])
_THUMB_REST_SPREAD = np.radians(40.0)   # angle from u toward v in the palm plane
_THUMB_REST_OPP = np.radians(25.0)      # tilt toward the palm side


def _deg(values: list[float]) -> np.ndarray:
    return np.radians(np.asarray(values, dtype=np.float64))


def shape(thumb: tuple[float, float, float, float], index: tuple[float, float, float, float],
          middle: tuple[float, float, float, float], ring: tuple[float, float, float, float],
          pinky: tuple[float, float, float, float]) -> np.ndarray:
    """A hand shape from per-finger angles in degrees: thumb (spread, opp, mcp, ip), others (abd, mcp, pip, dip)."""
    return _deg(list(thumb) + list(index) + list(middle) + list(ring) + list(pinky))


# Named hand shapes. Angles in degrees, see shape().
SHAPES: dict[str, np.ndarray] = {
    "relaxed": shape((0, 10, 15, 15), (0, 18, 28, 12), (0, 22, 32, 14), (0, 26, 36, 16), (0, 30, 38, 18)),
    "open": shape((5, 0, 5, 5), (2, 4, 6, 3), (0, 4, 6, 3), (-2, 5, 7, 3), (-4, 6, 8, 4)),
    "spread": shape((25, -5, 0, 5), (10, 2, 4, 2), (2, 2, 4, 2), (-8, 3, 5, 2), (-16, 4, 6, 3)),
    "flat": shape((-25, 15, 5, 5), (-4, 0, 2, 0), (0, 0, 2, 0), (3, 0, 2, 0), (7, 0, 3, 0)),
    "fist": shape((-25, 35, 20, 25), (-4, 88, 100, 55), (0, 90, 100, 55), (4, 90, 98, 55), (8, 88, 95, 55)),
    "thumbs_up": shape((50, -10, 0, 0), (-4, 88, 100, 55), (0, 90, 100, 55), (4, 90, 98, 55), (8, 88, 95, 55)),
    "phone_y": shape((45, -25, 0, 0), (-4, 85, 100, 55), (0, 88, 100, 55), (4, 88, 98, 55), (-20, 0, 5, 2)),
    "grip_phone": shape((-10, 45, 20, 20), (-2, 50, 55, 25), (0, 55, 60, 25), (2, 58, 62, 28), (4, 60, 65, 30)),
    "claw": shape((0, 25, 25, 25), (4, 35, 55, 35), (0, 38, 58, 38), (-4, 40, 60, 38), (-8, 42, 60, 40)),
    "handshake": shape((40, -5, 5, 5), (0, 12, 12, 5), (0, 14, 14, 6), (0, 16, 16, 6), (-2, 20, 18, 8)),
    "beckon_in": shape((0, 15, 20, 20), (0, 55, 85, 45), (0, 60, 90, 45), (0, 62, 90, 45), (0, 60, 88, 45)),
    "type": shape((-5, 40, 15, 25), (-2, 45, 50, 25), (0, 50, 55, 25), (2, 52, 58, 28), (4, 55, 60, 30)),
}


def hand_points(hand_length: float, hand_breadth: float, angles: np.ndarray) -> np.ndarray:
    """(T, 21, 3) hand-local joint positions (u, v, w) in metres from (T, 20) finger angles."""
    angles = np.atleast_2d(np.asarray(angles, dtype=np.float64))
    if angles.shape[-1] != NUM_FINGER_ANGLES:
        raise ValueError(f"finger angles need {NUM_FINGER_ANGLES} values per frame, got shape {angles.shape}")
    n = angles.shape[0]
    points = np.zeros((n, 21, 3))
    u, v, w = np.eye(3)
    for f in range(4):
        abd, mcp, pip, dip = (angles[:, 4 + 4 * f + k] for k in range(4))
        base = np.array([_MCP_U[f] * hand_length, _MCP_V[f] * hand_breadth, 0.0])
        heading = _REST_ABD[f] + abd
        direction = np.cos(heading)[:, None] * u + np.sin(heading)[:, None] * v
        bend = np.broadcast_to(w, (n, 3))
        first = 5 + 4 * f
        points[:, first] = base
        _chain(points, first, direction, bend, _PHALANX[f] * hand_length, (mcp, pip, dip))
    spread = _THUMB_REST_SPREAD + angles[:, 0]
    opp = _THUMB_REST_OPP + angles[:, 1]
    in_plane = np.cos(spread)[:, None] * u + np.sin(spread)[:, None] * v
    direction = np.cos(opp)[:, None] * in_plane + np.sin(opp)[:, None] * w
    # The thumb bends toward the palm centre (palm side, ulnar), perpendicular to its own axis.
    toward = np.broadcast_to(w - 0.6 * v, (n, 3))
    bend = toward - np.sum(toward * direction, axis=1, keepdims=True) * direction
    bend /= np.linalg.norm(bend, axis=1, keepdims=True)
    points[:, 1] = np.array([_THUMB_CMC[0] * hand_length, _THUMB_CMC[1] * hand_breadth, 0.0])
    _chain(points, 1, direction, bend, _THUMB_SEGMENTS * hand_length, (np.zeros(n), angles[:, 2], angles[:, 3]))
    return points


def _chain(points: np.ndarray, first: int, direction: np.ndarray, bend: np.ndarray,
           lengths: np.ndarray, flexions: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    """Fill points[:, first+1 : first+4] by rotating ``direction`` toward ``bend`` at each joint."""
    d, b = direction, bend
    for k, (length, theta) in enumerate(zip(lengths, flexions)):
        c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
        d, b = c * d + s * b, -s * d + c * b
        points[:, first + k + 1] = points[:, first + k] + length * d
