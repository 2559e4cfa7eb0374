"""A small kinematic model of the greeter robot for fast mode, following SimRobot's rules.

The robot moves only along the line to the person it approaches (fast mode has one person per
trial, straight ahead), so its pose is one number: the distance travelled toward the person.
The rules and limits are ``sim.robot.SimRobot``'s: every command replaces the running one;
HALT and WAIT stop the base at once and leave the robot idle; an approach accelerates up to
the speed limit, brakes, and arrives within ``arrive_tol`` of its stop distance, never closer
than the social distance plus ``safety_margin``; handshake, salute and acknowledge play their
arm motion after arriving, wave back plays it in place, each for ``sim.g1.ARM_MOTIONS``'s
duration. Not modelled: turning (the person is straight ahead) and the gait.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sg.robot import SOCIAL_DISTANCE_M, approach_speed, approach_stop_distance
from sg.types import APPROACHING_BEHAVIORS, Behavior, Command, RobotState
from sim.g1 import ARM_MOTIONS
from sim.robot import SimRobotConfig

_SIM = SimRobotConfig()


def _sim_arm_durations() -> dict[str, float]:
    return {behavior.value: float(motion.duration) for behavior, motion in ARM_MOTIONS.items()}


@dataclass(frozen=True)
class KinematicRobotConfig:
    """Limits and arm-motion durations (seconds); defaults are the simulated G1's."""

    max_speed: float = _SIM.max_speed          # m/s
    max_accel: float = _SIM.max_accel          # m/s^2
    arrive_tol: float = _SIM.arrive_tol        # m
    safety_margin: float = _SIM.safety_margin  # m kept beyond the social distance
    arm_durations: dict[str, float] = field(default_factory=_sim_arm_durations)

    def __post_init__(self):
        if not (self.max_speed > 0 and self.max_accel > 0):
            raise ValueError(f"KinematicRobotConfig: max_speed and max_accel must be > 0, "
                             f"got {self.max_speed}, {self.max_accel}")
        if not (self.arrive_tol >= 0 and self.safety_margin >= 0):
            raise ValueError(f"KinematicRobotConfig: arrive_tol and safety_margin must be >= 0, "
                             f"got {self.arrive_tol}, {self.safety_margin}")
        for name, seconds in self.arm_durations.items():
            if not seconds >= 0:
                raise ValueError(f"KinematicRobotConfig.arm_durations[{name!r}] must be >= 0, got {seconds}")


class KinematicRobot:
    """Implements sg Robot (``execute``, ``state``), plus ``advance(dt, person_distance)``."""

    def __init__(self, config: KinematicRobotConfig = KinematicRobotConfig()):
        self.config = config
        self.reset()

    def reset(self, t: float = 0.0) -> None:
        """Back at the start, idle."""
        self.t = float(t)
        self.travelled = 0.0          # metres moved toward the person
        self.speed = 0.0
        self.behavior = Behavior.NONE
        self._approaching = False
        self._arm_end: float | None = None
        self._stop_at = SOCIAL_DISTANCE_M

    def execute(self, command: Command) -> None:
        """Start a behaviour, replacing the running one; HALT and WAIT stop the base at once."""
        behavior = Behavior(command.behavior)
        if behavior is Behavior.NONE:
            return
        self.behavior = behavior
        self._arm_end = None
        if behavior in (Behavior.HALT, Behavior.WAIT):
            self.speed, self._approaching = 0.0, False
        elif behavior in APPROACHING_BEHAVIORS:
            self._stop_at = approach_stop_distance(command.stop_at)
            self._approaching = True
        else:
            self._approaching = False
            self._start_arm()

    def state(self) -> RobotState:
        """The robot's state now."""
        return RobotState(t=self.t, busy=self.busy, moving=self.speed > 1e-6, behavior=self.behavior,
                          base_xy=(self.travelled, 0.0), base_yaw=0.0, base_speed=self.speed)

    @property
    def busy(self) -> bool:
        """Approaching or playing an arm motion."""
        return self._approaching or self._arm_end is not None

    def advance(self, dt: float, person_distance: float) -> None:
        """Move the clock by ``dt``; ``person_distance`` is the true distance before moving."""
        self.t += dt
        if self._approaching:
            self._step_approach(dt, person_distance)
        else:
            self.speed = 0.0
            if self._arm_end is not None and self.t >= self._arm_end - 1e-9:
                self._arm_end = None

    def _step_approach(self, dt: float, distance: float) -> None:
        cfg = self.config
        remaining = distance - self._stop_at
        if remaining <= cfg.arrive_tol:
            self._arrive()
            return
        v = approach_speed(self.speed, remaining, dt, cfg.max_speed, cfg.max_accel, cfg.arrive_tol)
        keep_out = distance - (SOCIAL_DISTANCE_M + cfg.safety_margin)
        step = max(0.0, min(v * dt, remaining, keep_out))
        self.travelled += step
        self.speed = step / dt if dt > 0 else 0.0
        if step <= 1e-9 and v > 0:
            self._arrive()   # blocked by the social distance: stop here

    def _arrive(self) -> None:
        self._approaching = False
        self.speed = 0.0
        if self.behavior.value in self.config.arm_durations:
            self._start_arm()

    def _start_arm(self) -> None:
        self._arm_end = self.t + self.config.arm_durations.get(self.behavior.value, 0.0)
