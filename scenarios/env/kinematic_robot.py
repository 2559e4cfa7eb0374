"""A small kinematic model of the greeter robot for fast mode, with SimRobot's behaviour rules.

The robot moves only along the line to the person it approaches (fast mode has one person per
trial), so its pose is one number: the distance travelled toward the person. Rules, as the
world's robot follows them: an approach accelerates up to the speed limit, decelerates, and
stops at the commanded distance from the person, never closer than the social distance; a
halt stops the base at once and ends whatever was running; arm behaviours (wave back, and the
gesture after an approach) and wait take a fixed time; while busy, new commands other than
halt are ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from sg.robot import SOCIAL_DISTANCE_M
from sg.types import APPROACHING_BEHAVIORS, Behavior, Command, RobotState


def _default_durations() -> dict[str, float]:
    return {
        Behavior.WAVE_BACK.value: 2.0,
        Behavior.WAIT.value: 1.0,
        Behavior.HANDSHAKE.value: 3.0,
        Behavior.SALUTE.value: 2.0,
        Behavior.ACKNOWLEDGE.value: 2.0,
    }


@dataclass(frozen=True)
class KinematicRobotConfig:
    """Speed limits and behaviour durations (seconds) of the fast-mode robot."""

    max_speed: float = 0.5      # m/s, base
    max_accel: float = 1.0      # m/s^2, base
    arm_durations: dict[str, float] = field(default_factory=_default_durations)

    def __post_init__(self):
        if not (self.max_speed > 0 and self.max_accel > 0):
            raise ValueError(f"KinematicRobotConfig: max_speed and max_accel must be > 0, "
                             f"got {self.max_speed}, {self.max_accel}")
        for name, seconds in self.arm_durations.items():
            if not seconds >= 0:
                raise ValueError(f"KinematicRobotConfig.arm_durations[{name!r}] must be >= 0, got {seconds}")


@dataclass(frozen=True)
class Execution:
    """One behaviour the robot executed: when it started and ended, and whether it completed."""

    behavior: Behavior
    t_start: float
    t_end: float = math.nan
    completed: bool = False


class KinematicRobot:
    """Implements sg Robot: ``execute(command)``, ``state()``, plus ``advance(dt, distance)``."""

    def __init__(self, config: KinematicRobotConfig = KinematicRobotConfig()):
        self.config = config
        self.reset()

    def reset(self, t: float = 0.0) -> None:
        """Back at the start position, idle, with no history."""
        self.t = float(t)
        self.travelled = 0.0          # metres moved toward the person
        self.speed = 0.0
        self.history: list[Execution] = []
        self._active: Behavior | None = None
        self._phase = ""              # "base", "arm" or ""
        self._phase_end = math.nan    # end time of the arm phase
        self._stop_at = SOCIAL_DISTANCE_M

    # --- sg Robot -----------------------------------------------------------------------------

    def execute(self, command: Command) -> None:
        """Start a behaviour; HALT stops the base at once; others are ignored while busy."""
        behavior = Behavior(command.behavior)
        if behavior is Behavior.NONE:
            return
        if behavior is Behavior.HALT:
            self._finish(completed=False)
            self.speed = 0.0
            self.history.append(Execution(Behavior.HALT, self.t, self.t, True))
            return
        if self._active is not None:
            return
        self._active = behavior
        self.history.append(Execution(behavior, self.t))
        if behavior in APPROACHING_BEHAVIORS:
            self._phase = "base"
            self._stop_at = max(float(command.stop_at), SOCIAL_DISTANCE_M)
        else:
            self._start_arm_phase(behavior)

    def state(self) -> RobotState:
        """The robot's state now."""
        last = self.history[-1].behavior if self.history else Behavior.NONE
        return RobotState(
            t=self.t, busy=self._active is not None, moving=self.speed > 0.0,
            behavior=self._active or last, base_xy=(self.travelled, 0.0), base_yaw=0.0,
            base_speed=self.speed,
        )

    # --- simulation ---------------------------------------------------------------------------

    @property
    def busy(self) -> bool:
        """Executing a behaviour."""
        return self._active is not None

    def advance(self, dt: float, person_distance: float) -> None:
        """Move the clock by ``dt``; ``person_distance`` is the true distance before moving."""
        self.t += dt
        if self._phase == "base":
            remaining = max(person_distance - self._stop_at, 0.0)
            # Brake so the base stops at the commanded distance, not past it.
            braking_speed = math.sqrt(2.0 * self.config.max_accel * remaining)
            target = min(self.config.max_speed, braking_speed, remaining / dt if dt > 0 else 0.0)
            self.speed = min(target, self.speed + self.config.max_accel * dt)
            self.travelled += self.speed * dt
            if remaining - self.speed * dt <= 1e-3:
                self.speed = 0.0
                if self._active is Behavior.APPROACH:
                    self._finish(completed=True)
                else:
                    self._start_arm_phase(self._active)
        elif self._phase in ("arm", "hold") and self.t >= self._phase_end - 1e-9:
            self._finish(completed=True)

    def _start_arm_phase(self, behavior: Behavior) -> None:
        self._phase = "hold" if behavior is Behavior.WAIT else "arm"
        self._phase_end = self.t + self.config.arm_durations.get(behavior.value, 0.0)

    def _finish(self, completed: bool) -> None:
        if self._active is not None:
            i = max(i for i, e in enumerate(self.history) if e.behavior is self._active and math.isnan(e.t_end))
            e = self.history[i]
            self.history[i] = Execution(e.behavior, e.t_start, self.t, completed)
        self._active, self._phase, self._phase_end = None, "", math.nan
