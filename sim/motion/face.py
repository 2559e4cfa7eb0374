"""Rigid head points: a 68-point 300-W face template, eyes, ears and nose, in the head frame.

Coordinates are metres for a head of a 1.75 m adult, relative to the head pivot (top of the
neck): x forward, y the subject's left, z up. ``head_points`` scales them to a given head.
"""

from __future__ import annotations

import numpy as np

REFERENCE_STATURE_M = 1.75


def _face68() -> np.ndarray:
    pts = np.zeros((68, 3))
    # Jaw 0..16 runs from the subject's right temple around the chin to the left temple.
    phi = np.pi * np.arange(17) / 16
    pts[0:17] = np.stack([0.02 + 0.065 * np.sin(phi), -0.068 * np.cos(phi), 0.10 - 0.105 * np.sin(phi)], axis=1)
    brow_y = np.array([-0.055, -0.046, -0.036, -0.025, -0.013])
    brow_x = np.array([0.070, 0.082, 0.090, 0.094, 0.096])
    brow_z = np.array([0.124, 0.130, 0.132, 0.131, 0.128])
    pts[17:22] = np.stack([brow_x, brow_y, brow_z], axis=1)
    pts[22:27] = np.stack([brow_x[::-1], -brow_y[::-1], brow_z[::-1]], axis=1)
    pts[27:31] = np.stack([[0.095, 0.102, 0.110, 0.118], np.zeros(4), [0.112, 0.096, 0.080, 0.065]], axis=1)
    pts[31:36] = np.stack([[0.098, 0.103, 0.106, 0.103, 0.098], [-0.016, -0.008, 0.0, 0.008, 0.016],
                           [0.052, 0.049, 0.047, 0.049, 0.052]], axis=1)
    # Right eye 36..41: outer corner, two upper lid points, inner corner, two lower lid points.
    eye_y = np.array([-0.045, -0.036, -0.027, -0.018, -0.027, -0.036])
    eye_x = np.array([0.078, 0.085, 0.087, 0.088, 0.087, 0.085])
    eye_z = 0.11 + np.array([0.0, 0.004, 0.004, 0.0, -0.003, -0.003])
    pts[36:42] = np.stack([eye_x, eye_y, eye_z], axis=1)
    # Left eye 42..47 mirrors the right one, starting at the inner corner.
    mirror = [3, 2, 1, 0, 5, 4]
    pts[42:48] = np.stack([eye_x[mirror], -eye_y[mirror], eye_z[mirror]], axis=1)
    pts[48:55] = np.stack([[0.090, 0.097, 0.100, 0.101, 0.100, 0.097, 0.090],
                           [-0.025, -0.016, -0.007, 0.0, 0.007, 0.016, 0.025],
                           [0.025, 0.031, 0.034, 0.033, 0.034, 0.031, 0.025]], axis=1)
    pts[55:60] = np.stack([[0.095, 0.098, 0.099, 0.098, 0.095], [0.016, 0.007, 0.0, -0.007, -0.016],
                           [0.019, 0.015, 0.014, 0.015, 0.019]], axis=1)
    pts[60:65] = np.stack([[0.093, 0.097, 0.098, 0.097, 0.093], [-0.019, -0.007, 0.0, 0.007, 0.019],
                           [0.025, 0.027, 0.027, 0.027, 0.025]], axis=1)
    pts[65:68] = np.stack([[0.096, 0.097, 0.096], [0.007, 0.0, -0.007], [0.023, 0.023, 0.023]], axis=1)
    return pts


FACE68 = _face68()
NOSE_TIP = FACE68[30]
LEFT_EYE = FACE68[42:48].mean(axis=0)
RIGHT_EYE = FACE68[36:42].mean(axis=0)
LEFT_EAR = np.array([0.0, 0.075, 0.085])
RIGHT_EAR = np.array([0.0, -0.075, 0.085])
# Named surface points the gestures touch.
BROW_RIGHT = np.array([0.085, -0.040, 0.140])   # above the right eye, on the forehead
TEMPLE_RIGHT = np.array([0.060, -0.068, 0.125])
CROWN = np.array([-0.010, 0.0, 0.222])
HEAD_RADIUS = 0.085


def head_points(scale: float) -> np.ndarray:
    """(73, 3) rigid head points: nose, left eye, right eye, left ear, right ear, then face 0..67."""
    return scale * np.vstack([NOSE_TIP, LEFT_EYE, RIGHT_EYE, LEFT_EAR, RIGHT_EAR, FACE68])
