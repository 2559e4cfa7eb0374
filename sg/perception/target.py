"""Target selection: evaluate every visible person, then keep focus on one tracked target.

As in the paper (§4.3: "the system evaluates visible candidates during target selection and then
focuses on the tracked target for behavior control"). Each candidate gets a score: a confident
interaction gesture counts most, then a present face, then nearness, then being central in the
image. The current target keeps its place unless a challenger beats it by a margin for several
consecutive frames, or it leaves the view, so focus does not flicker between people.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from sg.control.observation import PersonState
from sg.core.types import BEHAVIOR_MAP, Behavior

_FACE_GATED = frozenset(c for c, (_, needs_face) in BEHAVIOR_MAP.items() if needs_face)


@dataclass(frozen=True)
class TargetConfig:
    """Weights and hysteresis of target selection."""

    gesture_weight: float = 2.0     # a confident gesture with a robot behaviour (face-gated ones need the face)
    face_weight: float = 0.5        # face present
    proximity_weight: float = 1.0   # times 1 / (1 + distance in metres)
    centrality_weight: float = 0.5  # times 1 - |x_center - W/2| / (W/2)
    switch_margin: float = 0.5      # a challenger must beat the target's score by this much
    switch_frames: int = 3          # ... on this many consecutive frames
    candidate_max_age_s: float = 0.1  # only people seen this recently are candidates
    hold_s: float = 0.5             # the target is kept this long after it was last seen

    def __post_init__(self) -> None:
        for name in ("gesture_weight", "face_weight", "proximity_weight", "centrality_weight",
                     "switch_margin", "candidate_max_age_s", "hold_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"TargetConfig.{name}: expected a finite number >= 0, got {value}")
        if self.switch_frames < 1:
            raise ValueError(f"TargetConfig.switch_frames: expected >= 1, got {self.switch_frames}")


def engaging(person: PersonState) -> bool:
    """Whether the person shows a confident gesture the robot would respond to."""
    label = person.confident_label
    if label is None or label not in BEHAVIOR_MAP or BEHAVIOR_MAP[label][0] == Behavior.NONE:
        return False
    return label not in _FACE_GATED or person.face_present


def candidate_score(person: PersonState, image_width: float, config: TargetConfig = TargetConfig()) -> float:
    """How strongly this person asks to be the robot's focus."""
    score = config.gesture_weight * engaging(person) + config.face_weight * person.face_present
    if math.isfinite(person.distance) and person.distance >= 0:
        score += config.proximity_weight / (1.0 + person.distance)
    x1, _, x2, _ = (float(v) for v in person.xyxy)
    half = max(image_width / 2.0, 1.0)
    if math.isfinite(x1 + x2):
        score += config.centrality_weight * max(0.0, 1.0 - abs((x1 + x2) / 2.0 - half) / half)
    return score


class TargetSelector:
    """Chooses and holds the person the greeter focuses on."""

    def __init__(self, config: TargetConfig = TargetConfig()):
        self.config = config
        self.reset()

    def reset(self) -> None:
        """No target, no pending switch."""
        self.target: int | None = None
        self._challenger: int | None = None
        self._challenger_frames = 0

    def select(self, people: Sequence[PersonState], t: float, image_width: float = 640.0) -> int | None:
        """Update and return the target track id (None when nobody is in view)."""
        cfg = self.config
        by_id = {p.track_id: p for p in people}
        current = by_id.get(self.target) if self.target is not None else None
        if current is None or t - current.last_seen > cfg.hold_s:
            self.target, current = None, None
        candidates = [p for p in people if t - p.last_seen <= cfg.candidate_max_age_s]
        if not candidates:
            self._challenger, self._challenger_frames = None, 0
            return self.target
        scores = {p.track_id: candidate_score(p, image_width, cfg) for p in candidates}
        # Highest score first; ties go to the lower (older) track id so the choice is deterministic.
        best = min(scores, key=lambda tid: (-scores[tid], tid))
        if current is None:
            self.target = best
            self._challenger, self._challenger_frames = None, 0
            return self.target
        if best == self.target:
            self._challenger, self._challenger_frames = None, 0
            return self.target
        own = scores.get(self.target, candidate_score(current, image_width, cfg))
        if scores[best] > own + cfg.switch_margin:
            self._challenger_frames = self._challenger_frames + 1 if best == self._challenger else 1
            self._challenger = best
            if self._challenger_frames >= cfg.switch_frames:
                self.target = best
                self._challenger, self._challenger_frames = None, 0
        else:
            self._challenger, self._challenger_frames = None, 0
        return self.target
