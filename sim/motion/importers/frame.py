"""To the participant frame: units, up axis, facing and floor; then resampling and smoothing.

The participant frame (sg-recording/1): metres, +x the way the person faces, +y the person's
left, +z up, origin on the floor between the feet at frame 0. Facing comes from the hip and
shoulder lines at frame 0 (forward = left x up, so left stays left); the floor is the lowest
foot keypoint over the clip; the origin is the midpoint of the ankles at frame 0.
"""

from __future__ import annotations

import math

import numpy as np

from sg.core import skeleton as sk
from sim.motion.importers import MotionImportError
from sim.motion.importers.templates import body_axes

UNIT_SCALES = {"m": 1.0, "dm": 0.1, "cm": 0.01, "mm": 0.001, "inch": 0.0254}
# Rotations taking a source's up axis to +z (each a proper rotation, so no side is mirrored).
UP_ROTATIONS = {
    "z": np.eye(3),
    "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    "-z": np.diag([1.0, -1.0, -1.0]),
    "-y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
}
MIRROR_X = np.diag([-1.0, 1.0, 1.0])
PLAUSIBLE_HEIGHT_M = (0.9, 2.5)          # joint-to-joint extent of a standing adult or child
TYPICAL_HEIGHT_M = 1.6
LEFT_ANKLE, RIGHT_ANKLE = 15, 16
FOOT_POINTS = (15, 16, 17, 18, 19, 20, 21, 22)
SMOOTHERS = ("none", "savgol", "oneeuro")


def guess_units(extent: float, source: str) -> str:
    """The unit that makes a skeleton ``extent`` (file units, up axis) the most human height."""
    best = None
    for name, scale in UNIT_SCALES.items():
        height = extent * scale
        if PLAUSIBLE_HEIGHT_M[0] <= height <= PLAUSIBLE_HEIGHT_M[1]:
            score = abs(math.log(height / TYPICAL_HEIGHT_M))
            if best is None or score < best[0]:
                best = (score, name)
    if best is None:
        raise MotionImportError(f"{source}: field 'units': a skeleton {extent:g} units tall is no human height in "
                                f"{', '.join(UNIT_SCALES)}; pass --units")
    return best[1]


def guess_up(points: np.ndarray, top: np.ndarray, bottom: np.ndarray) -> str:
    """'y', 'z', '-y' or '-z': the axis of largest extent among y and z, signed from ``bottom`` to ``top``."""
    extent = np.ptp(points, axis=0)
    axis = 1 if extent[1] >= extent[2] else 2
    sign = "" if top[axis] >= bottom[axis] else "-"
    return sign + "yz"[axis - 1]


def left_vector(joints: np.ndarray) -> np.ndarray:
    """(..., 3) horizontal left-pointing vector from the hip and shoulder lines of (..., 133, 3) keypoints."""
    left = (joints[..., sk.LEFT_HIP, :] - joints[..., sk.RIGHT_HIP, :]
            + joints[..., sk.LEFT_SHOULDER, :] - joints[..., sk.RIGHT_SHOULDER, :])
    return left * np.array([1.0, 1.0, 0.0])


def to_participant_frame(joints: np.ndarray, source: str) -> tuple[np.ndarray, dict]:
    """Rotate about z and shift z-up metre keypoints into the participant frame; also say how."""
    left = left_vector(joints[0])
    if not np.all(np.isfinite(left)) or np.linalg.norm(left) < 1e-3:
        raise MotionImportError(f"{source}: field 'joints': frame 0 has no hip and shoulder line (missing, or left "
                                "and right coincide), so its facing is unknown")
    axes = body_axes(left)
    yaw = math.atan2(axes[1, 0], axes[0, 0])
    rot = axes.T                                     # world -> (forward, left, up)
    out = joints @ rot.T
    floor = float(np.nanmin(out[:, FOOT_POINTS, 2]))
    origin = 0.5 * (out[0, LEFT_ANKLE] + out[0, RIGHT_ANKLE])
    out = out - np.array([origin[0], origin[1], floor])
    return out, {"facing_yaw_deg": round(math.degrees(yaw), 3), "floor_m": round(floor, 4),
                 "origin_xy_m": [round(float(origin[0]), 4), round(float(origin[1]), 4)]}


def resample(joints: np.ndarray, source_fps: float, fps: float) -> np.ndarray:
    """Linearly interpolate (T, K, 3) positions from ``source_fps`` to ``fps`` over the same span."""
    n = joints.shape[0]
    if n == 1 or abs(source_fps - fps) < 1e-9:
        return joints.copy()
    count = int(math.floor((n - 1) * fps / source_fps + 1e-6)) + 1
    x = np.arange(count) * (source_fps / fps)
    i0 = np.minimum(np.floor(x + 1e-9).astype(int), n - 1)
    i1 = np.minimum(i0 + 1, n - 1)
    a = np.clip(x - i0, 0.0, 1.0)[:, None, None]
    return (1.0 - a) * joints[i0] + a * joints[i1]


def savgol(joints: np.ndarray, fps: float, window_s: float = 0.2, order: int = 2) -> np.ndarray:
    """Savitzky-Golay along time (window ~0.2 s, odd, >= 5 frames; quadratic)."""
    from scipy.signal import savgol_filter

    window = max(5, int(round(window_s * fps)) | 1)
    window = min(window, joints.shape[0] if joints.shape[0] % 2 else joints.shape[0] - 1)
    if window <= order + 1:
        return joints.copy()
    return savgol_filter(joints, window, order, axis=0, mode="interp")


def one_euro(joints: np.ndarray, fps: float, min_cutoff: float = 1.5, beta: float = 5.0,
             d_cutoff: float = 1.0) -> np.ndarray:
    """One-Euro filter per keypoint (cutoff Hz = min_cutoff + beta x speed in m/s), causal."""
    def alpha(cutoff: np.ndarray | float) -> np.ndarray | float:
        tau = 1.0 / (2.0 * math.pi * cutoff)
        return 1.0 / (1.0 + tau * fps)

    out = np.empty_like(joints)
    out[0] = joints[0]
    speed = np.zeros(joints.shape[1:])
    for t in range(1, joints.shape[0]):
        velocity = (joints[t] - out[t - 1]) * fps
        speed = speed + alpha(d_cutoff) * (velocity - speed)
        cutoff = min_cutoff + beta * np.linalg.norm(speed, axis=-1, keepdims=True)
        out[t] = out[t - 1] + alpha(cutoff) * (joints[t] - out[t - 1])
    return out


def smooth(joints: np.ndarray, method: str, fps: float) -> np.ndarray:
    """Apply the named smoother (none, savgol, oneeuro) to (T, K, 3) positions."""
    if method == "none":
        return joints.copy()
    if method == "savgol":
        return savgol(joints, fps)
    if method == "oneeuro":
        return one_euro(joints, fps)
    raise MotionImportError(f"--smooth: unknown smoother {method!r}; known: {', '.join(SMOOTHERS)}")


SMOOTHER_PARAMS = {"none": {}, "savgol": {"window_s": 0.2, "polyorder": 2},
                   "oneeuro": {"min_cutoff_hz": 1.5, "beta_per_mps": 5.0, "d_cutoff_hz": 1.0}}
