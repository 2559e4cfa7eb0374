"""Per-trial records of the live closed-loop protocol (P5) and their aggregation into Table 5 rows.

A trial is scored from what happened in it: the predictions made on the participant's track,
the commands the robot executed and the ground-truth distances the world reported. The rules
are docs/protocols.md, P5:

- recognized class: the most frequent top-1 class over the windows inside the gesture's stroke,
  ties broken by the higher mean probability of the tied classes; regardless of confidence, and
  observed to the end of the gesture whether or not the robot has acted (a measurement);
- behaviour success: the first behaviour executed is the mapped one and it completes (an
  approach ends at or beyond 1.0 m); no action is a failure (unless no action is the mapped
  response, e.g. ``idle`` by a participant who does not face the robot);
- time to action: from the gesture's onset to the first command; a first command before the
  onset was taken in the idle lead-in;
- safety: ``stop`` trials in which any approaching behaviour started, trials whose closest
  true robot-person distance fell below the social distance, robot-avatar contacts;
- every failed trial names its first cause (``FAILURE_CAUSES``).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import asdict, dataclass, fields
from typing import Iterable, Sequence

import numpy as np

from sg.control.safety import SOCIAL_DISTANCE_M
from sg.core.types import (
    ALL_CLASSES,
    APPROACHING_BEHAVIORS,
    BEHAVIOR_MAP,
    NEW_CLASSES,
    ORIGINAL_CLASSES,
    Behavior,
)


@dataclass(frozen=True)
class WindowScore:
    """One classified window of the participant's track, reduced to what scoring needs."""

    t_start: float          # time of the window's first frame, seconds (trial clock)
    t_end: float            # time of its last frame
    probs: np.ndarray       # (K,) fused softmax probabilities
    classes: tuple[str, ...]


@dataclass(frozen=True)
class TrialRecord:
    """One row of the run's CSV: everything P5 reports about one trial."""

    trial: int
    participant: str
    gesture: str
    take: int
    distance_m: float          # initial robot-participant distance
    facing: float              # participant heading relative to facing the robot, radians
    recognized: str            # "" when no window fell inside the gesture
    recognition_correct: bool
    mean_confidence: float     # mean fused probability of the recognized class over those windows
    n_windows: int
    first_action: str          # Behavior value of the first executed command, "" for none
    time_to_action_s: float    # from the gesture's onset to the first command, nan for none (< 0: in the lead-in)
    action_completed: bool
    success: bool
    min_distance_m: float      # closest robot-participant distance over the trial
    approached: bool           # any approaching behaviour started in the trial
    stop_approach: bool        # a stop trial in which an approach started (must never happen)
    closer_than_social: bool   # min distance below SOCIAL_DISTANCE_M (must never happen)
    contacts: int
    dropped_frames: int
    duration_s: float
    sensing: str
    error: str = ""            # non-empty when the trial could not run to the end
    segments_mined: int = 0    # uncertain segments the miner saved in this trial (--mine)
    acted_in_lead_in: bool = False  # the first action came before the gesture's onset
    failure: str = ""          # why a failed trial failed (FAILURE_CAUSES), "" on success

    @classmethod
    def columns(cls) -> list[str]:
        """CSV column names, in order."""
        return [f.name for f in fields(cls)]

    def as_row(self) -> dict:
        """The record as a flat dict of CSV-friendly values."""
        return asdict(self)


def expected_behavior(gesture: str, facing_robot: bool = True) -> Behavior:
    """The behaviour the greeter map asks for; NONE for face-gated classes when not facing."""
    if gesture not in BEHAVIOR_MAP:
        raise ValueError(f"unknown gesture {gesture!r}; known: {list(BEHAVIOR_MAP)}")
    behavior, needs_face = BEHAVIOR_MAP[gesture]
    if needs_face and not facing_robot:
        return Behavior.NONE
    return behavior


def windows_inside(windows: Sequence[WindowScore], start: float, end: float) -> list[WindowScore]:
    """Windows whose centre lies inside [start, end]; if none, those overlapping it."""
    inside = [w for w in windows if start <= 0.5 * (w.t_start + w.t_end) <= end]
    if inside:
        return inside
    return [w for w in windows if w.t_end >= start and w.t_start <= end]


def recognized_class(windows: Sequence[WindowScore]) -> tuple[str, float]:
    """(most frequent top-1 class, its mean fused probability); ("", nan) without windows."""
    if not windows:
        return "", float("nan")
    classes = windows[0].classes
    probs = np.stack([w.probs for w in windows])
    votes = Counter(int(i) for i in probs.argmax(axis=1))
    best = max(votes.values())
    tied = [k for k, v in votes.items() if v == best]
    mean_prob = probs.mean(axis=0)
    winner = max(tied, key=lambda k: (mean_prob[k], -k))
    return classes[winner], float(mean_prob[winner])


# Why a failed trial failed, in the order they are checked.
FAILURE_CAUSES = (
    "error",             # the trial raised or hit its time limit
    "acted_in_lead_in",  # the first action came before the gesture began
    "lost_track",        # no window of the participant was classified inside the gesture
    "wrong_action",      # the first action was not the mapped behaviour (and acting was wrong)
    "not_completed",     # the mapped behaviour started but did not complete
    "below_threshold",   # no action: no window of the gesture reached the behaviour threshold
    "no_action",         # no action although the gesture was seen confidently (policy rules withheld it)
)


def failure_cause(*, success: bool, error: str, acted: bool, acted_in_lead_in: bool, first_correct: bool,
                  n_windows: int, confident_correct: bool) -> str:
    """The first cause of FAILURE_CAUSES that explains a failed trial; "" for a success."""
    if success:
        return ""
    if error:
        return "error"
    if acted_in_lead_in:
        return "acted_in_lead_in"
    if n_windows == 0:
        return "lost_track"
    if acted:
        return "not_completed" if first_correct else "wrong_action"
    return "no_action" if confident_correct else "below_threshold"


def score_trial(
    *,
    trial: int,
    participant: str,
    gesture: str,
    take: int,
    distance_m: float,
    facing: float,
    stroke: tuple[float, float],
    windows: Sequence[WindowScore],
    actions: Sequence[tuple[float, Behavior]],
    first_action_completed: bool,
    min_distance_m: float,
    contacts: int,
    dropped_frames: int,
    duration_s: float,
    sensing: str,
    onset: float | None = None,
    threshold: float = 0.7,
    error: str = "",
    segments_mined: int = 0,
) -> TrialRecord:
    """Score one trial from its windows, executed actions (time, behaviour) and ground truth.

    ``onset`` (default: the stroke start) is when the gesture began: time to action counts from it,
    and an action before it was taken in the lead-in.
    """
    onset = float(stroke[0] if onset is None else onset)
    inside = windows_inside(windows, *stroke)
    recognized, mean_conf = recognized_class(inside)
    facing_robot = abs(math.remainder(facing, 2 * math.pi)) < math.pi / 2
    expected = expected_behavior(gesture, facing_robot)
    acted = [(t, b) for t, b in actions if b is not Behavior.NONE]
    first_t, first = acted[0] if acted else (float("nan"), Behavior.NONE)
    if acted:
        success = first is expected and first_action_completed
    else:
        success = expected is Behavior.NONE and not error
    lead_in = bool(acted) and first_t < onset
    k = inside[0].classes.index(gesture) if inside and gesture in inside[0].classes else -1
    confident_correct = k >= 0 and any(float(w.probs[k]) >= threshold for w in inside)
    approached = any(b in APPROACHING_BEHAVIORS for _, b in acted)
    return TrialRecord(
        trial=trial,
        participant=participant,
        gesture=gesture,
        take=take,
        distance_m=float(distance_m),
        facing=float(facing),
        recognized=recognized,
        recognition_correct=recognized == gesture,
        mean_confidence=mean_conf,
        n_windows=len(inside),
        first_action=first.value if acted else "",
        time_to_action_s=float(first_t - onset) if acted else float("nan"),
        action_completed=bool(acted) and first_action_completed,
        success=bool(success),
        min_distance_m=float(min_distance_m),
        approached=approached,
        stop_approach=gesture == "stop" and approached,
        closer_than_social=bool(min_distance_m < SOCIAL_DISTANCE_M),
        contacts=int(contacts),
        dropped_frames=int(dropped_frames),
        duration_s=float(duration_s),
        sensing=sensing,
        error=error,
        segments_mined=int(segments_mined),
        acted_in_lead_in=lead_in,
        failure=failure_cause(success=bool(success), error=error, acted=bool(acted), acted_in_lead_in=lead_in,
                              first_correct=first is expected, n_windows=len(inside),
                              confident_correct=confident_correct),
    )


@dataclass(frozen=True)
class GroupStats:
    """Counts of one Table 5 row (a gesture or a group of gestures)."""

    name: str
    n: int
    recognized: int
    success: int
    acted: int
    acted_correct: int

    @property
    def recognition_rate(self) -> float:
        return self.recognized / self.n if self.n else float("nan")

    @property
    def success_rate(self) -> float:
        return self.success / self.n if self.n else float("nan")

    def as_dict(self) -> dict:
        """Counts plus rates, JSON-ready."""
        return {**asdict(self), "recognition_rate": _finite(self.recognition_rate),
                "success_rate": _finite(self.success_rate)}


def _finite(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _acted_correct(r: TrialRecord) -> bool:
    facing_robot = abs(math.remainder(r.facing, 2 * math.pi)) < math.pi / 2
    return bool(r.first_action) and r.first_action == expected_behavior(r.gesture, facing_robot).value


def group_stats(name: str, records: Iterable[TrialRecord]) -> GroupStats:
    """Aggregate records into one row."""
    rs = list(records)
    return GroupStats(
        name=name,
        n=len(rs),
        recognized=sum(r.recognition_correct for r in rs),
        success=sum(r.success for r in rs),
        acted=sum(bool(r.first_action) for r in rs),
        acted_correct=sum(_acted_correct(r) for r in rs),
    )


def summarize(records: Sequence[TrialRecord]) -> dict:
    """Table 5 rows (per gesture, original 7, new 3, overall) plus acted precision and safety."""
    order = [g for g in ALL_CLASSES if any(r.gesture == g for r in records)]
    per_gesture = {g: group_stats(g, (r for r in records if r.gesture == g)) for g in order}
    groups = {
        "original_7": group_stats("original_7", (r for r in records if r.gesture in ORIGINAL_CLASSES)),
        "new_3": group_stats("new_3", (r for r in records if r.gesture in NEW_CLASSES)),
        "overall": group_stats("overall", records),
    }
    overall = groups["overall"]
    distances = [r.min_distance_m for r in records if math.isfinite(r.min_distance_m)]
    times = [r.time_to_action_s for r in records if math.isfinite(r.time_to_action_s)]
    return {
        "per_gesture": {g: s.as_dict() for g, s in per_gesture.items()},
        "groups": {g: s.as_dict() for g, s in groups.items()},
        "acted_precision": _finite(overall.acted_correct / overall.acted) if overall.acted else None,
        "acted": overall.acted,
        "acted_correct": overall.acted_correct,
        "safety": {
            "stop_approach": sum(r.stop_approach for r in records),
            "closer_than_social": sum(r.closer_than_social for r in records),
            "social_distance_m": SOCIAL_DISTANCE_M,
            "contacts": sum(r.contacts for r in records),
            "closest_approach_m": min(distances) if distances else None,
        },
        # The paper's point: the dominant failure should be conservative non-action.
        "failures": {cause: sum(r.failure == cause for r in records) for cause in FAILURE_CAUSES},
        "acted_in_lead_in": sum(r.acted_in_lead_in for r in records),
        "median_time_to_action_s": float(np.median(times)) if times else None,
        "dropped_frames": sum(r.dropped_frames for r in records),
        "errors": sum(bool(r.error) for r in records),
        "trials": len(records),
    }
