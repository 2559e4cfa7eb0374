"""Fast mode: recorded perception traces replayed into the robot's loop, with the real G1 backend over the simulated link.

The loop's edges: a camera that is the replay's clock (one tiny frame per recorded frame), a
perception that replays what the stack saw of the participant (``TraceReplay.step``), and
``sg.hardware.g1.G1Robot`` over ``sim.robot.SimLink``, integrated one frame at a time as the
world does. Perception was recorded with a robot that stood still; the robot's own motion is
simulated: the participant stands where the recording saw them (the recorded true distance, at
the bearing of the recorded box), and the replay sees them from the robot's odometry pose. The
true distance is the distance from there, the perceived distance the recorded estimate scaled
by the same proportion (its error is relative), and the box moves sideways to the bearing from
there (out of the camera's field of view, the person is not seen).

What the replay cannot reproduce: how the person would look from closer (the recognizer sees the
recorded windows, the box keeps its size) and a person who reacts to the robot. After the
recording ends the last frame is held: the person stays in view, still tracked, and the
recognizer's last window is repeated at its stride, as it would keep classifying a person who
stands still.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from scenarios.env.session import TrialInfo
from scenarios.env.traces import TraceSet
from sg.control import PersonState
from sg.core.types import Frame, Prediction, Track
from sg.hardware.g1 import G1Robot
from sg.perception.camera_model import PinholeCamera
from sg.perception.stack import PerceptionOutput
from sim.robot import SimLink, robot_config

PAPER_FACE_HYSTERESIS = (0.6, 0.4)
_PIXELS = np.zeros((2, 2, 3), np.uint8)  # fast mode has no images: the frame only carries the clock


class TraceCamera:
    """Fast mode's camera: a frame per replayed frame, on the replay's clock."""

    def __init__(self, replay: "TraceReplay"):
        self.replay = replay

    def read(self) -> Frame:
        """The current frame of the replay (its index is the replay's frame)."""
        return Frame(_PIXELS, self.replay.t, self.replay.i)

    def close(self) -> None:
        """Nothing to release."""


class TraceReplay:
    """A session Backend over a ``TraceSet``: trace camera, trace perception (``step``), G1 over SimLink."""

    sensing = "replay"
    images = False

    def __init__(self, traces: TraceSet, face_hysteresis: tuple[float, float] = PAPER_FACE_HYSTERESIS):
        self.traces = traces
        self.classes = traces.classes
        self.fps = traces.fps
        self.window = int(traces.meta["window"])
        self.stride = int(traces.meta["stride"])
        self.num_trials = traces.num_trials
        self.image_size = traces.image_size
        self.face_hysteresis = (float(face_hysteresis[0]), float(face_hysteresis[1]))
        self.camera = TraceCamera(self)
        self.perception = self
        self.link = SimLink()
        self.camera_model = PinholeCamera.from_hfov(*traces.image_size, float(traces.meta["hfov_rad"]))
        self.robot = G1Robot(self.link, robot_config(self.camera_model), clock=lambda: self.t)
        self._half_fov = 0.5 * self.camera_model.hfov_rad
        self.i = 0
        self._n = 0
        self._frames: dict[str, np.ndarray] = {}
        self._predictions_of: dict[int, list[Prediction | None]] = {}   # traces are immutable: build once
        self._held: Prediction | None = None

    @property
    def t(self) -> float:
        """The trial clock: the replayed frame's time."""
        return self.i / self.fps

    def set_face_hysteresis(self, on: float, off: float) -> None:
        """Replay face presence with other EMA thresholds (takes effect at the next trial)."""
        if not 0.0 <= off <= on <= 1.0:
            raise ValueError(f"face hysteresis needs 0 <= off <= on <= 1, got on={on}, off={off}")
        self.face_hysteresis = (float(on), float(off))

    def begin(self, index: int, rng: np.random.Generator) -> TrialInfo:
        """Start replaying trial ``index`` with the robot at the start (``rng`` unused: a replay is fixed)."""
        del rng  # The trial is fully recorded.
        if not 0 <= index < self.num_trials:
            raise IndexError(f"trial {index} out of range: the traces hold {self.num_trials} trials")
        tr = self.traces.trials
        self._frames = self.traces.trial_frames(index)
        self._n = int(tr["length"][index])
        self.i = 0
        self.robot.reset(0.0)
        self.link.reset(0.0)
        self._face = self._face_presence(self._frames)
        if index not in self._predictions_of:
            self._predictions_of[index] = self._prediction_objects(self._frames)
        self._predictions = self._predictions_of[index]
        self._true = self._frames["true_distance"].tolist()
        self._held = None
        stroke = tr["stroke"][index]
        return TrialInfo(
            index=int(index), gesture=str(tr["gesture"][index]), participant=str(tr["participant"][index]),
            take=int(tr["take"][index]), facing=float(tr["facing"][index]),
            distance0=float(tr["distance0"][index]), stroke=(float(stroke[0]), float(stroke[1])),
            onset=float(tr["onset"][index]), end=float(tr["end"][index]), duration=float(tr["duration"][index]),
        )

    def _face_presence(self, f: dict[str, np.ndarray]) -> np.ndarray:
        if self.face_hysteresis == PAPER_FACE_HYSTERESIS:
            return f["face_present"]
        on, off = self.face_hysteresis
        present, state, last_track = np.zeros(self._n, bool), False, -1
        for i in range(self._n):
            if not f["visible"][i] or f["track_id"][i] != last_track:
                state = False   # a new track starts without a face, as perception's EMA does
            last_track = int(f["track_id"][i]) if f["visible"][i] else -1
            score = float(f["face_score"][i])
            state = score > on if not state else score >= off
            present[i] = state and bool(f["visible"][i])
        return present

    def _prediction_objects(self, f: dict[str, np.ndarray]) -> list[Prediction | None]:
        """One shared Prediction per recorded window (frozen objects, safe to share)."""
        out: list[Prediction | None] = [None] * self._n
        last_t, last = math.nan, None
        for i in range(self._n):
            if not f["has_pred"][i]:
                last_t, last = math.nan, None
            elif f["pred_t"][i] != last_t:
                last_t = float(f["pred_t"][i])
                last = Prediction(
                    track_id=int(f["track_id"][i]), classes=self.classes,
                    fused=f["fused"][i].copy(), body=f["body"][i].copy(), hand=f["hand"][i].copy(),
                    u=float(f["u"][i]), u_terms=tuple(float(x) for x in f["u_terms"][i]), t=last_t,
                )
            out[i] = last
        return out

    # --- the loop's perception ------------------------------------------------------------------

    def reset(self) -> None:
        """Nothing to forget: ``begin`` starts each trial's replay."""

    def step(self, frame: Frame) -> PerceptionOutput:
        """What the stack saw of the participant at this frame, seen from where the robot is now."""
        f, i = self._frames, min(frame.index, self._n - 1)
        now = float(frame.t)
        if not f["visible"][i]:
            return PerceptionOutput(now, (), (), (), (), (), None, {})
        true, bearing = self._seen_from_robot(i)
        if abs(bearing) >= self._half_fov:
            return PerceptionOutput(now, (), (), (), (), (), None, {})
        prediction, fresh = self._prediction(frame.index, i, now)
        confident = int(f["confident"][i])
        held_s = max(frame.index - (self._n - 1), 0) / self.fps
        recorded = float(f["distance"][i])
        xyxy = f["xyxy"][i].copy()
        xyxy[[0, 2]] += self._column(bearing) - 0.5 * (xyxy[0] + xyxy[2])
        person = PersonState(
            track_id=int(f["track_id"][i]), prediction=prediction,
            confident_label=self.classes[confident] if confident >= 0 else None,
            face_present=bool(self._face[i]), distance=recorded * true / self._true[i] if self._true[i] > 0 else recorded,
            xyxy=xyxy, last_seen=float(f["last_seen"][i]) + held_s, face_score=float(f["face_score"][i]),
        )
        track = Track(person.track_id, xyxy, 1.0)
        return PerceptionOutput(now, (track,), (), (prediction,) if fresh else (), (), (person,), person.track_id, {})

    def _prediction(self, index: int, i: int, now: float) -> tuple[Prediction | None, bool]:
        """(the latest prediction, whether it was made at this frame)."""
        recorded = self._predictions[i]
        if index < self._n:
            return recorded, recorded is not None and (i == 0 or self._predictions[i - 1] is not recorded)
        if recorded is None:
            return None, False
        last = self._held or recorded
        if now - last.t >= self.stride / self.fps - 1e-9:
            self._held = last = dataclasses.replace(last, t=now)
            return last, True
        return last, False

    def _column(self, bearing: float) -> float:
        """The image column of a bearing (radians, positive to the robot's left)."""
        return self.camera_model.column(bearing)

    def _seen_from_robot(self, i: int) -> tuple[float, float]:
        """(true distance, bearing) of the participant of recorded frame ``i`` from the robot's odometry pose."""
        f = self._frames
        bearing0 = 0.0
        if f["visible"][i]:
            bearing0 = self.camera_model.bearing(0.5 * float(f["xyxy"][i][0] + f["xyxy"][i][2]))
        px, py = self._true[i] * math.cos(bearing0), self._true[i] * math.sin(bearing0)
        x, y, yaw, _ = self.link.odometry()
        return math.hypot(px - x, py - y), math.remainder(math.atan2(py - y, px - x) - yaw, math.tau)

    # --- the world --------------------------------------------------------------------------------

    def advance(self) -> None:
        """One frame: the replay moves on (or holds its last frame), the robot's body follows its commands."""
        self.i += 1
        self.link.step(self.t)

    def person_distance(self, i: int) -> float:
        """Scorer only: the ground-truth distance from the robot's odometry pose to where the recording saw the person."""
        return self._seen_from_robot(min(self.i, self._n - 1))[0]

    def person_for_box(self, xyxy: np.ndarray) -> int | None:
        """Scorer only: the trace holds the participant alone."""
        return 0

    def contacts(self) -> int:
        """The replay has no bodies to touch."""
        return 0

    def close(self) -> None:
        """Stop the robot."""
        self.robot.close()
