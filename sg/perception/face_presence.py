"""Face presence per track: an exponential moving average of face evidence with hysteresis.

The evidence of one frame is the face confidence from the pose estimator, counted only while the
face is turned toward the camera (|yaw| within ``max_abs_yaw``). Presence turns on when the EMA
rises above 0.6 and off when it falls below 0.4 (paper Table 7), so it does not flicker.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class FacePresenceConfig:
    """Face-presence filter; thresholds are the paper's enter / hold values."""

    on_threshold: float = 0.6     # presence turns on above this
    off_threshold: float = 0.4    # and off below this
    time_constant_s: float = 0.2  # EMA time constant; alpha = 1 - exp(-dt / tau), robust to dropped frames
    max_abs_yaw: float = 0.6      # a face turned further away than this (normalised yaw) counts as absent
    fps: float = 30.0             # frame rate assumed for a track's first frame

    def __post_init__(self) -> None:
        if not 0.0 <= self.off_threshold <= self.on_threshold <= 1.0:
            raise ValueError(
                f"FacePresenceConfig: need 0 <= off_threshold <= on_threshold <= 1, "
                f"got off={self.off_threshold}, on={self.on_threshold}"
            )
        if not self.time_constant_s > 0:
            raise ValueError(f"FacePresenceConfig.time_constant_s: expected > 0, got {self.time_constant_s}")
        if not self.fps > 0:
            raise ValueError(f"FacePresenceConfig.fps: expected > 0, got {self.fps}")
        if not self.max_abs_yaw > 0:
            raise ValueError(f"FacePresenceConfig.max_abs_yaw: expected > 0, got {self.max_abs_yaw}")


def face_evidence(face, max_abs_yaw: float) -> float:
    """Evidence in [0, 1] that a frontal face is visible, from (yaw, pitch, conf)."""
    yaw, conf = float(face[0]), float(face[2])
    if not (math.isfinite(yaw) and math.isfinite(conf)) or abs(yaw) > max_abs_yaw:
        return 0.0
    return min(max(conf, 0.0), 1.0)


class FacePresence:
    """Per-track face-presence filters; starts absent (score 0) for a new track."""

    def __init__(self, config: FacePresenceConfig = FacePresenceConfig()):
        self.config = config
        self._score: dict[int, float] = {}
        self._present: dict[int, bool] = {}
        self._t: dict[int, float] = {}

    def update(self, track_id: int, face, t: float) -> bool:
        """Fold in one frame's face (yaw, pitch, conf) at time ``t``; return whether the face is present."""
        evidence = face_evidence(face, self.config.max_abs_yaw)
        last_t = self._t.get(track_id)
        if last_t is None:
            score = evidence * (1.0 - math.exp(-1.0 / self.config.fps / self.config.time_constant_s))
        else:
            dt = t - last_t
            if dt <= 0:  # a repeated frame carries no new evidence
                return self._present[track_id]
            alpha = 1.0 - math.exp(-dt / self.config.time_constant_s)
            score = self._score[track_id] + alpha * (evidence - self._score[track_id])
        present = self._present.get(track_id, False)
        if present and score < self.config.off_threshold:
            present = False
        elif not present and score > self.config.on_threshold:
            present = True
        self._score[track_id], self._present[track_id], self._t[track_id] = score, present, t
        return present

    def present(self, track_id: int) -> bool:
        """Current presence of a track (False when never seen)."""
        return self._present.get(track_id, False)

    def score(self, track_id: int) -> float:
        """Current EMA value of a track (0 when never seen)."""
        return self._score.get(track_id, 0.0)

    def forget(self, track_id: int) -> None:
        """Drop a track's filter."""
        for d in (self._score, self._present, self._t):
            d.pop(track_id, None)

    def reset(self) -> None:
        """Drop every filter."""
        self._score.clear()
        self._present.clear()
        self._t.clear()
