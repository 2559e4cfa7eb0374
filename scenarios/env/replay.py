"""Fast mode: replay recorded perception traces and simulate the robot with a kinematic model.

Perception is replayed as it was recorded with a robot that stood still; the robot's own motion
is simulated, so the ground-truth distance shrinks by the distance the robot has travelled
toward the person, and the perceived distance by the same proportion (its error is relative). What the replay cannot reproduce: how
the person would look from closer (the recognizer sees the recorded windows) and a person who
reacts to the robot. After the recording ends, the last frame is held (no new predictions).
"""

from __future__ import annotations

import math

import numpy as np

from scenarios.env.kinematic_robot import KinematicRobot, KinematicRobotConfig
from scenarios.env.session import TrialInfo
from scenarios.env.traces import TraceSet
from sg.control import PersonState
from sg.types import Command, Prediction, RobotState

PAPER_FACE_HYSTERESIS = (0.6, 0.4)


class TraceReplay:
    """A session Backend over a ``TraceSet``."""

    sensing = "replay"

    def __init__(self, traces: TraceSet, robot: KinematicRobotConfig = KinematicRobotConfig(),
                 face_hysteresis: tuple[float, float] = PAPER_FACE_HYSTERESIS):
        self.traces = traces
        self.classes = traces.classes
        self.fps = traces.fps
        self.window = int(traces.meta.get("window", 16))
        self.num_trials = traces.num_trials
        self.image_size = traces.image_size
        self.robot = KinematicRobot(robot)
        self.face_hysteresis = (float(face_hysteresis[0]), float(face_hysteresis[1]))
        self._frames: dict[str, np.ndarray] = {}
        self._i = 0
        self._n = 0
        self._predictions_of: dict[int, list[Prediction | None]] = {}   # traces are immutable: build once

    def set_face_hysteresis(self, on: float, off: float) -> None:
        """Replay face presence with other EMA thresholds (takes effect at the next trial)."""
        if not 0.0 <= off <= on <= 1.0:
            raise ValueError(f"face hysteresis needs 0 <= off <= on <= 1, got on={on}, off={off}")
        self.face_hysteresis = (float(on), float(off))

    def begin(self, index: int, rng: np.random.Generator) -> TrialInfo:
        """Start replaying trial ``index`` (``rng`` unused: a replay is fixed)."""
        del rng  # The trial is fully recorded.
        if not 0 <= index < self.num_trials:
            raise IndexError(f"trial {index} out of range: the traces hold {self.num_trials} trials")
        tr = self.traces.trials
        self._frames = self.traces.trial_frames(index)
        self._n = int(tr["length"][index])
        self._i = 0
        self.robot.reset()
        self._face = self._face_presence(self._frames)
        if index not in self._predictions_of:
            self._predictions_of[index] = self._prediction_objects(self._frames)
        self._predictions = self._predictions_of[index]
        self._true = self._frames["true_distance"].tolist()
        stroke = tr["stroke"][index]
        return TrialInfo(
            index=int(index), gesture=str(tr["gesture"][index]), participant=str(tr["participant"][index]),
            take=int(tr["take"][index]), facing=float(tr["facing"][index]),
            distance0=float(tr["distance0"][index]), stroke=(float(stroke[0]), float(stroke[1])),
            duration=self._n / self.fps,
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

    @property
    def _row(self) -> int:
        return min(self._i, self._n - 1)

    @property
    def _held_s(self) -> float:
        """How long the last frame has been held: the person stays in view, still tracked."""
        return max(self._i - (self._n - 1), 0) / self.fps

    def perceive(self) -> tuple[tuple[PersonState, ...], int | None, list[Prediction]]:
        """The target person as recorded, seen from where the robot is now."""
        f, i = self._frames, self._row
        if not f["visible"][i]:
            return (), None, []
        prediction = self._predictions[i]
        fresh = (prediction is not None and self._i < self._n
                 and (i == 0 or self._predictions[i - 1] is not prediction))
        confident = int(f["confident"][i])
        person = PersonState(
            track_id=int(f["track_id"][i]), prediction=prediction,
            confident_label=self.classes[confident] if confident >= 0 else None,
            face_present=bool(self._face[i]), distance=self._perceived_distance(i),
            xyxy=f["xyxy"][i].copy(), last_seen=float(f["last_seen"][i]) + self._held_s, face_score=float(f["face_score"][i]),
        )
        return (person,), person.track_id, [prediction] if fresh else []

    def _perceived_distance(self, i: int) -> float:
        """The recorded distance estimate scaled to where the robot is now (its error is relative)."""
        recorded, true = float(self._frames["distance"][i]), self._true[i]
        if not (math.isfinite(recorded) and true > 0):
            return recorded
        return recorded * (true - self.robot.travelled) / true

    def execute(self, command: Command) -> None:
        """Send a command to the kinematic robot."""
        self.robot.execute(command)

    def robot_state(self) -> RobotState:
        """The kinematic robot's state."""
        return self.robot.state()

    def advance(self) -> None:
        """One frame: the robot moves, the replay moves on (or holds its last frame)."""
        self.robot.advance(1.0 / self.fps, self.true_distance())
        self._i += 1

    def true_distance(self) -> float:
        """Recorded ground-truth distance less what the robot has travelled."""
        return self._true[self._row] - self.robot.travelled

    def contacts(self) -> int:
        """The kinematic model has no contacts (it never comes closer than the stop distance)."""
        return 0

    def camera_image(self) -> np.ndarray | None:
        """Fast mode has no camera."""
        return None

    def close(self) -> None:
        """Nothing to release."""
