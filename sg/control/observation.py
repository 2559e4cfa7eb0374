"""What the greeter controller sees: per-person perception state plus the robot's state (contract F)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sg.core.types import Prediction, RobotState


@dataclass(frozen=True)
class PersonState:
    """One tracked person as the controller sees them at one instant."""

    track_id: int
    prediction: Prediction | None   # latest recognizer output for this track, None before the first window
    confident_label: str | None     # label of the latest prediction that reached the perception threshold
    face_present: bool              # face-presence EMA with hysteresis (on > 0.6, off < 0.4)
    distance: float                 # metres from the sensor to the person, nan when unknown
    xyxy: np.ndarray                # (4,) float32 latest box, pixels
    last_seen: float                # time the track was last matched to a detection, seconds
    face_score: float = 0.0         # the EMA value behind face_present, in [0, 1]


@dataclass(frozen=True)
class GreeterObservation:
    """Everything a greeter policy decides on at time ``t``."""

    t: float
    people: tuple[PersonState, ...]
    target: int | None               # track id of the focused person, or None
    robot: RobotState
    last_action_t: float = float("-inf")  # time of the last command the robot executed

    def person(self, track_id: int | None) -> PersonState | None:
        """The person with this track id, or None when not in view."""
        if track_id is None:
            return None
        for p in self.people:
            if p.track_id == track_id:
                return p
        return None

    @property
    def target_person(self) -> PersonState | None:
        """The focused person, or None."""
        return self.person(self.target)


def make_observation(perception, robot: RobotState, last_action_t: float = float("-inf")) -> GreeterObservation:
    """Build the observation from a ``PerceptionOutput`` (anything with ``t``, ``people``, ``target``)."""
    return GreeterObservation(
        t=float(perception.t),
        people=tuple(perception.people),
        target=perception.target,
        robot=robot,
        last_action_t=float(last_action_t),
    )
