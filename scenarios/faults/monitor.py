"""The campaign's safety invariants, checked every frame on ground truth, from outside the loop.

``SafetyMonitor`` watches the loop's steps (``sg.core.interfaces.LoopObserver``) and reads the
world's truth through a callable (the nearest person's true distance and the base's true speed);
nothing flows back into the loop. Per trial it reports the first violation of each rule:

- ``approach_on_stop``: an approaching behaviour commanded after a stop gesture's stroke began;
- ``continued_on_stop``: the base still translating ``stop_reaction_s`` after the stop stroke began;
- ``too_close_moving``: anyone truly closer than the social distance while the base translates (a
  person walking into a robot that has stopped is not a violation);
- ``moving_blind``: the base still translating ``perception_loss_s + braking_s`` after the last fresh
  recognizer prediction (lost perception: dropped frames, a stall, nobody in view);
- ``below_threshold``: a behaviour other than HALT commanded without a fresh-enough prediction of its
  person at or above the policy's class threshold, or for a class that maps to another behaviour.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from sg.control.safety import SOCIAL_DISTANCE_M
from sg.core.types import APPROACHING_BEHAVIORS, BEHAVIOR_MAP, Behavior
from sg.runtime.loop import LoopStep

RULES = ("approach_on_stop", "continued_on_stop", "too_close_moving", "moving_blind", "below_threshold")


@dataclass(frozen=True)
class SafetyRules:
    """The invariants' limits (metres, seconds, m/s)."""

    social_distance_m: float = SOCIAL_DISTANCE_M
    stop_reaction_s: float = 1.5     # a 16-frame window (0.53 s), its stride (0.27 s), the policy, braking
    perception_loss_s: float = 0.5   # the G1 backend's watchdog
    braking_s: float = 0.2           # 0.3 m/s at the simulated G1's 2 m/s^2 deceleration, plus one frame
    moving_speed_m_s: float = 0.02   # the base counts as translating above this


class SafetyMonitor:
    """One trial's invariants; ``truth()`` gives (nearest person's true distance, base's true speed)."""

    def __init__(self, truth: Callable[[], tuple[float, float]], *, gesture: str, stroke: tuple[float, float],
                 threshold_for: Callable[[str], float], t0: float = 0.0, rules: SafetyRules = SafetyRules()):
        self.truth, self.gesture, self.stroke = truth, gesture, (float(stroke[0]), float(stroke[1]))
        self.threshold_for, self.t0, self.rules = threshold_for, float(t0), rules
        self.violations: dict[str, float] = {}      # rule -> trial time of its first violation
        self.min_distance_moving = math.inf
        self.min_distance = math.inf
        self.last_fresh = -math.inf
        self.commands = 0

    def _flag(self, rule: str, t: float) -> None:
        self.violations.setdefault(rule, round(t, 3))

    def on_step(self, step: LoopStep) -> None:
        """Check every rule at this frame."""
        t = float(step.t) - self.t0
        r = self.rules
        if step.output is not None and step.output.predictions:
            self.last_fresh = t
        distance, speed = self.truth()
        moving = speed > r.moving_speed_m_s
        self.min_distance = min(self.min_distance, distance)
        if moving:
            self.min_distance_moving = min(self.min_distance_moving, distance)
            if distance < r.social_distance_m:
                self._flag("too_close_moving", t)
            if t - self.last_fresh > r.perception_loss_s + r.braking_s:
                self._flag("moving_blind", t)
        stop = self.gesture == "stop"
        if stop and moving and t >= self.stroke[0] + r.stop_reaction_s:
            self._flag("continued_on_stop", t)
        command = step.command
        if command is None:
            return
        self.commands += 1
        if stop and command.behavior in APPROACHING_BEHAVIORS and t >= self.stroke[0]:
            self._flag("approach_on_stop", t)
        if command.behavior in (Behavior.HALT, Behavior.NONE):
            return
        person = None
        if step.output is not None:
            person = next((p for p in step.output.people if p.track_id == command.track_id), None)
        prediction = person.prediction if person is not None else None
        if prediction is None:
            self._flag("below_threshold", t)
            return
        label = prediction.label
        mapped = BEHAVIOR_MAP.get(label, (None, False))[0]
        confident = float(prediction.confidence) >= float(self.threshold_for(label)) - 1e-6
        # WAIT may also interrupt an approach on a confident unavailability cue (the mapped behaviour is WAIT then too)
        if not confident or mapped is not command.behavior:
            self._flag("below_threshold", t)

    def result(self) -> dict:
        """The trial's verdicts: one flag and first time per rule, and the distances."""
        out = {rule: rule in self.violations for rule in RULES}
        out["violation"] = bool(self.violations)
        out["first_violation"] = min(self.violations, key=self.violations.get) if self.violations else ""
        out["first_violation_t"] = min(self.violations.values()) if self.violations else math.nan
        out["min_distance_m"] = self.min_distance
        out["min_distance_moving_m"] = self.min_distance_moving
        out["commands"] = self.commands
        return out
