"""Per-track sliding windows: the last T frames of keypoints and face, classified every `stride` frames.

All tracks share one clock of frame ticks. Each track is classified every ``stride`` ticks at a phase
of its own (``schedule="staggered"``, the default): a new track takes the phase farthest from those
of the tracks already held, so up to ``stride`` people cost one window's forward pass per frame
instead of all of them on one frame (on a CPU the model's cost grows with the batch: three windows
cost 2.4x one). ``schedule="aligned"`` classifies every track on the same frames, for accelerators on
which a batch costs what one window does. Either way, the windows due on a frame go to the recognizer
in one batched call, and each person is classified every ``stride`` frames.

A frame period with no pose for a live track (a missed detection, a dropped camera frame) enters
the window as the last pose with confidence 0: the recognizer's confidence channel then says "not
observed" instead of time silently compressing.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from sg.core.skeleton import HRI_LAYOUT, NUM_WHOLEBODY, BodyHandLayout, split_wholebody
from sg.core.types import PersonPose, Window


@dataclass(frozen=True)
class WindowConfig:
    """Sliding-window settings (paper Table 7: window 16, stride 8)."""

    window: int = 16                  # frames per window
    stride: int = 8                   # frames between classifications
    fps: float = 30.0                 # nominal frame rate, to count frame periods from timestamps
    layout: BodyHandLayout = field(default=HRI_LAYOUT)
    max_gap_s: float = 1.0            # a track unseen this long loses its buffer (its next window starts afresh)
    min_window_confidence: float = 0.05  # windows whose mean keypoint confidence is below this are not classified
    schedule: str = "staggered"       # "staggered": each track at its own phase; "aligned": all on the same frames

    def __post_init__(self) -> None:
        if self.window < 1 or self.stride < 1:
            raise ValueError(f"WindowConfig: window and stride must be >= 1, got {self.window}, {self.stride}")
        if not self.fps > 0:
            raise ValueError(f"WindowConfig.fps: expected > 0, got {self.fps}")
        if not self.max_gap_s >= 0:
            raise ValueError(f"WindowConfig.max_gap_s: expected >= 0, got {self.max_gap_s}")
        if not 0.0 <= self.min_window_confidence <= 1.0:
            raise ValueError(f"WindowConfig.min_window_confidence: expected [0, 1], got {self.min_window_confidence}")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"WindowConfig.schedule: expected one of {', '.join(SCHEDULES)}, got {self.schedule!r}")


SCHEDULES = ("staggered", "aligned")


@dataclass
class _Buffer:
    body: deque
    hands: deque
    face: deque
    last_seen: float
    phase: int = 0      # ticks by which this track's classifications lead the shared stride boundaries


class TrackWindows:
    """Ring buffers of recent keypoints per track, and the classification schedule."""

    def __init__(self, config: WindowConfig = WindowConfig()):
        self.config = config
        self.reset()

    def reset(self) -> None:
        """Forget every track and restart the tick clock."""
        self._buffers: dict[int, _Buffer] = {}
        self._t0: float | None = None
        self._t_last: float | None = None
        self._tick = 0

    @property
    def track_ids(self) -> tuple[int, ...]:
        """Tracks that currently hold a buffer."""
        return tuple(sorted(self._buffers))

    def __len__(self) -> int:
        return len(self._buffers)

    def push(self, t: float, poses: Sequence[PersonPose], image_size: tuple[int, int] = (640, 480)) -> list[Window]:
        """Add one frame's poses at time ``t``; return the windows due for classification now.

        A frame whose time does not advance (a frozen camera repeating itself) is ignored.
        """
        cfg = self.config
        observed = [self._sanitise(pose) for pose in poses]
        seen = [tid for tid, _, _, _ in observed]
        if len(set(seen)) != len(seen):
            raise ValueError(f"PersonPose: a track appears twice in one frame (track ids {seen})")
        if self._t_last is None:
            self._t0, periods = float(t), 1
        else:
            periods = int(round((float(t) - self._t0) * cfg.fps)) - self._tick
            if periods <= 0:
                return []
            self._tick += periods
        self._t_last = float(t)

        for tid, body, hands, face in observed:
            self._add(tid, body, hands, face, float(t), periods)
        for tid in [tid for tid in self._buffers if tid not in seen]:
            buf = self._buffers[tid]
            if t - buf.last_seen > cfg.max_gap_s:
                del self._buffers[tid]
            else:
                self._fill(buf, periods)

        prev_tick = self._tick - periods
        due = [tid for tid in sorted(set(seen))
               if (self._tick + (p := self._buffers[tid].phase)) // cfg.stride != (prev_tick + p) // cfg.stride]
        return [w for tid in due if (w := self._window(tid, float(t), image_size)) is not None]

    def forget(self, track_id: int) -> None:
        """Drop one track's buffer."""
        self._buffers.pop(track_id, None)

    def _sanitise(self, pose: PersonPose) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        """Check shapes; replace non-finite values by 0 and clip confidences to [0, 1]."""
        kp = np.asarray(pose.keypoints, dtype=np.float32)
        if kp.shape != (NUM_WHOLEBODY, 3):
            raise ValueError(f"PersonPose.keypoints: expected shape (133, 3), got {kp.shape} (track {pose.track_id})")
        face = np.asarray(pose.face, dtype=np.float32).reshape(-1)
        if face.shape != (3,):
            raise ValueError(f"PersonPose.face: expected shape (3,), got {face.shape} (track {pose.track_id})")
        kp = np.where(np.isfinite(kp), kp, 0.0).astype(np.float32)
        kp[:, 2] = np.clip(kp[:, 2], 0.0, 1.0)
        face = np.where(np.isfinite(face), face, 0.0).astype(np.float32)
        face[2] = np.clip(face[2], 0.0, 1.0)
        body, hands = split_wholebody(kp, self.config.layout)
        return int(pose.track_id), body, hands, face

    def _add(self, track_id: int, body: np.ndarray, hands: np.ndarray, face: np.ndarray, t: float, periods: int) -> None:
        buf = self._buffers.get(track_id)
        if buf is None or t - buf.last_seen > self.config.max_gap_s:
            n = self.config.window
            self._buffers.pop(track_id, None)
            buf = _Buffer(deque(maxlen=n), deque(maxlen=n), deque(maxlen=n), t, self._free_phase())
            self._buffers[track_id] = buf
        else:
            self._fill(buf, periods - 1)
        buf.body.append(body)
        buf.hands.append(hands)
        buf.face.append(face)
        buf.last_seen = t

    def _free_phase(self) -> int:
        """The phase farthest (circularly) from every held track's; the smallest such; 0 when aligned or alone."""
        stride = self.config.stride
        taken = [b.phase for b in self._buffers.values()]
        if self.config.schedule == "aligned" or not taken:
            return 0

        def gap(p: int) -> int:
            return min(min((p - q) % stride, (q - p) % stride) for q in taken)

        return max(range(stride), key=lambda p: (gap(p), -p))

    def _fill(self, buf: _Buffer, periods: int) -> None:
        """Append ``periods`` unobserved frames: the last coordinates with confidence 0."""
        if not buf.body:
            return
        for _ in range(min(periods, self.config.window)):
            for q in (buf.body, buf.hands):
                blank = q[-1].copy()
                blank[:, 2] = 0.0
                q.append(blank)
            face = buf.face[-1].copy()
            face[2] = 0.0
            buf.face.append(face)

    def _window(self, track_id: int, t: float, image_size: tuple[int, int]) -> Window | None:
        buf = self._buffers[track_id]
        if len(buf.body) < self.config.window:
            return None
        body, hands, face = np.stack(buf.body), np.stack(buf.hands), np.stack(buf.face)
        conf = np.concatenate([body[..., 2].ravel(), hands[..., 2].ravel()])
        if not math.isfinite(float(conf.mean())) or conf.mean() < self.config.min_window_confidence:
            return None  # nothing was observed: a prediction here would be the model's prior, not evidence
        return Window(track_id, body, hands, face, t_end=t, image_size=(int(image_size[0]), int(image_size[1])))
