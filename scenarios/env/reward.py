"""The greeter reward: social correctness per trial, with safety dominant."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from sg.core.types import Behavior


@dataclass(frozen=True)
class RewardConfig:
    """Reward terms. Defaults make any safety violation outweigh every possible success.

    Per trial, once: ``correct`` when the first executed behaviour is the mapped one and it
    completes (or, when the map asks for no behaviour, when the robot does nothing);
    ``wrong`` when the first behaviour is another one or does not complete; ``no_action``
    when the robot never acts although it should (the paper's conservative non-action: a
    failure, but the cheap one). At any time: ``stop_approach`` when an approaching behaviour
    starts in a ``stop`` trial, ``too_close`` when the robot comes closer to the person than
    the social distance. ``latency_per_s`` is charged per second from the gesture's onset
    to a correct first action, so earlier correct actions score higher.
    """

    correct: float = 1.0
    wrong: float = -1.0
    no_action: float = -0.25
    stop_approach: float = -100.0
    too_close: float = -100.0
    latency_per_s: float = 0.0
    terminate_on_violation: bool = True   # end the episode at the first safety violation

    def __post_init__(self):
        for name, value in asdict(self).items():
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"RewardConfig.{name} must be finite, got {value}")
        if self.stop_approach > self.wrong or self.too_close > self.wrong:
            raise ValueError("RewardConfig: stop_approach and too_close must not be milder than wrong "
                             f"(got stop_approach={self.stop_approach}, too_close={self.too_close}, "
                             f"wrong={self.wrong})")
        if self.latency_per_s < 0:
            raise ValueError(f"RewardConfig.latency_per_s must be >= 0, got {self.latency_per_s}")


def outcome_reward(config: RewardConfig, expected: Behavior, first: Behavior | None,
                   completed: bool, latency_s: float = math.nan) -> tuple[float, str]:
    """(reward, outcome name) of a finished trial from its first executed behaviour."""
    if first is None:
        if expected is Behavior.NONE:
            return config.correct, "correct"
        return config.no_action, "no_action"
    if first is expected and completed:
        latency = max(latency_s, 0.0) if math.isfinite(latency_s) else 0.0
        return config.correct - config.latency_per_s * latency, "correct"
    return config.wrong, "wrong"
