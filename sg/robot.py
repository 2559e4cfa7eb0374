"""The Robot interface: what executes a greeter command (G1 in MuJoCo, or the real G1)."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from sg.types import Command, RobotState

SOCIAL_DISTANCE_M = 1.0  # an approach never brings the robot closer than this to a person


@runtime_checkable
class Robot(Protocol):
    """Executes behaviours and reports its state."""

    def execute(self, command: Command) -> None:
        """Start a behaviour; ``HALT`` must stop all base motion at once."""
        ...

    def state(self) -> RobotState:
        """The robot's current state."""
        ...
