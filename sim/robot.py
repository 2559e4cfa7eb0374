"""SimRobot: the G1 executing greeter commands in the world (sg Robot).

Physical: the 29 joints are driven by their position actuators (kp 500) with real arm
dynamics, while the pelvis is held by a weld to a mocap support (as unitree_mujoco's elastic
band holds the robot up). Kinematic: the support, i.e. the base, moves along a planned path
with speed, acceleration and turn-rate limits; the legs play a gait animation while it moves.
Safety is enforced here regardless of the command: the base never comes closer than
``SOCIAL_DISTANCE_M`` to any person (ground-truth positions), and HALT stops the base at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from sg.robot import SOCIAL_DISTANCE_M, approach_speed, approach_stop_distance
from sg.types import APPROACHING_BEHAVIORS, Behavior, Command, RobotState
from sim.g1 import ARM_MOTIONS, STAND_CTRL, gait_targets


@dataclass(frozen=True)
class SimRobotConfig:
    """Base-motion limits of the simulated G1 (a cautious greeter walk)."""

    max_speed: float = 0.5        # m/s
    max_accel: float = 0.5        # m/s^2
    max_turn_rate: float = 1.0    # rad/s
    arrive_tol: float = 0.005     # m: an approach has arrived within this of its stop distance
    gait_hz: float = 1.6          # leg-swing frequency at full speed
    safety_margin: float = 0.01   # m kept beyond SOCIAL_DISTANCE_M


class SimRobot:
    """Turns Commands into base motion and joint targets, one frame at a time."""

    def __init__(self, people_xy: Callable[[], np.ndarray], person_for_track: Callable[[int | None], int | None],
                 config: SimRobotConfig = SimRobotConfig()):
        self._people_xy = people_xy
        self._person_for_track = person_for_track
        self.config = config
        self.reset(0.0)

    def reset(self, t: float) -> None:
        """Stand at the origin facing +x, idle."""
        self.t = t
        self.xy = np.zeros(2)
        self.yaw = 0.0
        self.speed = 0.0
        self.behavior = Behavior.NONE
        self._target: int | None = None
        self._stop_at = SOCIAL_DISTANCE_M
        self._approaching = False
        self._arm_start: float | None = None
        self._gait_phase = 0.0
        self.commands: list[Command] = []

    # --- sg Robot --------------------------------------------------------------------------------
    def execute(self, command: Command) -> None:
        """Start a behaviour; HALT stops all base motion at once."""
        self.commands.append(command)
        b = command.behavior
        if b == Behavior.NONE:
            return
        self.behavior = b
        self._arm_start = None
        if b in (Behavior.HALT, Behavior.WAIT):
            self.speed = 0.0
            self._approaching = False
            return
        if b in APPROACHING_BEHAVIORS:
            self._target = self._resolve_target(command.track_id)
            self._stop_at = approach_stop_distance(command.stop_at)
            self._approaching = self._target is not None
            if not self._approaching and b != Behavior.APPROACH:
                self._arm_start = self.t  # nobody to walk to: perform the gesture in place
        else:  # wave back: an arm motion in place
            self._approaching = False
            self._arm_start = self.t

    def state(self) -> RobotState:
        """The robot's current state."""
        return RobotState(t=self.t, busy=self.busy, moving=self.speed > 1e-6, behavior=self.behavior,
                          base_xy=(float(self.xy[0]), float(self.xy[1])), base_yaw=float(self.yaw),
                          base_speed=float(self.speed))

    @property
    def busy(self) -> bool:
        """Executing an approach or an arm motion."""
        return self._approaching or self._arm_start is not None

    # --- stepping --------------------------------------------------------------------------------
    def update(self, t: float, dt: float) -> np.ndarray:
        """Advance the base by dt to time t; return the (29,) joint targets."""
        self.t = t
        cfg = self.config
        if self._approaching:
            self._step_approach(dt)
        else:
            self.speed = 0.0
        if self.speed > 1e-6:
            self._gait_phase += 2 * np.pi * cfg.gait_hz * dt
            return gait_targets(self._gait_phase, self.speed / cfg.max_speed)
        if self._arm_start is not None:
            motion = ARM_MOTIONS.get(self.behavior)
            elapsed = t - self._arm_start
            if motion is None or elapsed >= motion.duration:
                self._arm_start = None
            else:
                return motion.targets(elapsed)
        return STAND_CTRL.copy()

    def _resolve_target(self, track_id: int | None) -> int | None:
        person = self._person_for_track(track_id)
        if person is not None:
            return person
        people = self._people_xy()
        if len(people) == 0:
            return None
        # The person nearest the robot's heading (the one the greeter is looking at).
        rel = people - self.xy
        bearing = np.abs(np.angle(np.exp(1j * (np.arctan2(rel[:, 1], rel[:, 0]) - self.yaw))))
        return int(np.argmin(bearing + 0.1 * np.linalg.norm(rel, axis=1)))

    def _step_approach(self, dt: float) -> None:
        cfg = self.config
        people = self._people_xy()
        if self._target is None or self._target >= len(people):
            self._approaching = False
            self.speed = 0.0
            return
        rel = people[self._target] - self.xy
        dist = float(np.linalg.norm(rel))
        want_yaw = float(np.arctan2(rel[1], rel[0]))
        err = float(np.angle(np.exp(1j * (want_yaw - self.yaw))))
        self.yaw += float(np.clip(err, -cfg.max_turn_rate * dt, cfg.max_turn_rate * dt))
        remaining = dist - self._stop_at
        if remaining <= cfg.arrive_tol:
            self._finish_approach()
            return
        v = approach_speed(self.speed, remaining, dt, cfg.max_speed, cfg.max_accel, cfg.arrive_tol)
        heading = np.array([np.cos(self.yaw), np.sin(self.yaw)])
        step = min(v * dt, remaining)
        step = self._safe_step(heading, step, people)
        self.xy = self.xy + heading * step
        self.speed = step / dt if dt > 0 else 0.0
        if step <= 1e-9 and v > 0:
            self._finish_approach()  # blocked by the social distance to someone: stop here

    def _safe_step(self, heading: np.ndarray, step: float, people: np.ndarray) -> float:
        """Largest step <= ``step`` along heading that keeps every person beyond the social distance."""
        limit = SOCIAL_DISTANCE_M + self.config.safety_margin
        for q in people:
            rel = self.xy - q
            # |rel + s*h|^2 = limit^2  ->  s^2 + 2 b s + c = 0
            b, c = float(np.dot(rel, heading)), float(np.dot(rel, rel) - limit**2)
            if c <= 0:
                return 0.0 if b < 0 else step  # already inside: only moving away is allowed
            disc = b * b - c
            if disc > 0 and -b - np.sqrt(disc) >= 0:
                step = min(step, max(0.0, -b - np.sqrt(disc)))
        return step

    def _finish_approach(self) -> None:
        self._approaching = False
        self.speed = 0.0
        if self.behavior in ARM_MOTIONS:
            self._arm_start = self.t
