"""The one camera model of the robot's head camera: pinhole intrinsics, field of view, bearing, distance.

The simulated head camera, the perception stack, the ONNX pose path and the G1 backend all use it,
so a field of view is stated once (``D435_COLOR``) and every figure derived from it agrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PinholeCamera:
    """Square-pixel pinhole camera with its principal point at the image centre."""

    width: int
    height: int
    fovy_rad: float   # vertical field of view

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"PinholeCamera: width and height must be positive, got {self.width} x {self.height}")
        if not 0.0 < self.fovy_rad < math.pi:
            raise ValueError(f"PinholeCamera.fovy_rad: expected (0, pi), got {self.fovy_rad}")

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_rad: float) -> "PinholeCamera":
        """The camera of this image size with horizontal field of view ``hfov_rad``."""
        if not 0.0 < hfov_rad < math.pi:
            raise ValueError(f"PinholeCamera: hfov_rad expected (0, pi), got {hfov_rad}")
        return cls(int(width), int(height), 2.0 * math.atan(math.tan(0.5 * hfov_rad) * height / width))

    def resized(self, width: int, height: int) -> "PinholeCamera":
        """The same lens at another capture size of the same vertical extent."""
        return PinholeCamera(int(width), int(height), self.fovy_rad)

    @property
    def focal_px(self) -> float:
        """Focal length, pixels."""
        return 0.5 * self.height / math.tan(0.5 * self.fovy_rad)

    @property
    def hfov_rad(self) -> float:
        """Horizontal field of view."""
        return 2.0 * math.atan(0.5 * self.width / self.focal_px)

    def bearing(self, x_px: float) -> float:
        """Horizontal angle of image column ``x_px`` from the optical axis, radians, positive to the left."""
        return math.atan2(0.5 * self.width - float(x_px), self.focal_px)

    def column(self, bearing: float) -> float:
        """Image column at horizontal angle ``bearing`` (the inverse of ``bearing``)."""
        return 0.5 * self.width - self.focal_px * math.tan(float(bearing))

    def distance_from_box(self, xyxy: np.ndarray, person_height_m: float = 1.7) -> float:
        """Metres to a standing person from the height of their box; NaN for a box cut by the image edge."""
        _, y1, _, y2 = (float(v) for v in np.asarray(xyxy, float).reshape(4))
        box_h = y2 - y1
        if person_height_m <= 0 or box_h <= 1 or y1 <= 1 or y2 >= self.height - 1:
            return float("nan")
        return self.focal_px * float(person_height_m) / box_h


# Intel RealSense D435(i) colour stream (the G1's head camera) at 640 x 480: 42.5 deg vertical.
D435_COLOR = PinholeCamera(640, 480, math.radians(42.5))
