"""The greeter Policy interface (contract F): observation in, at most one command out."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from sg.control.observation import GreeterObservation
from sg.types import Command


@runtime_checkable
class Policy(Protocol):
    """Maps what the robot perceives to greeter behaviour, one decision per frame."""

    def decide(self, obs: GreeterObservation, now: float) -> Command | None:
        """The command to execute now, or None to keep doing what the robot is doing."""
        ...

    def reset(self) -> None:
        """Forget all per-episode memory (call between trials)."""
        ...
