"""One greeter trial at a time, frame by frame, over a perception backend (fast or full mode).

The session owns the bookkeeping both environment variants share, with the rules of
``scenarios.trial.run_trial`` (the P5 trial of ``scenarios.greeter``) so a policy tuned here is
judged the same way there: which behaviours the robot executed (every command is sent; the
robot replaces the running behaviour, and a second command before the first finished marks the
first as interrupted, hence not completed), when the first one finished
and whether it completed, the closest robot-person distance, safety violations, the windows
classified on the participant, the trial's reward and its P5 record (``score_trial``).

A trial ends ``settle_s`` after the first behaviour finished, ``action_timeout_s`` after the
first behaviour started, or, with no action, ``decision_timeout_s`` after the stroke ends (not
before the recording ends); a replay past its recording holds the last frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np

from scenarios.metrics import TrialRecord, WindowScore, expected_behavior, score_trial
from scenarios.trial import TrialConfig, armed_view
from sg.control import GreeterObservation, PersonState
from sg.robot import SOCIAL_DISTANCE_M
from sg.types import APPROACHING_BEHAVIORS, Behavior, Command, Prediction, RobotState
from scenarios.env.reward import RewardConfig, outcome_reward


@dataclass(frozen=True)
class TrialInfo:
    """Ground truth of one trial."""

    index: int
    gesture: str
    participant: str
    take: int
    facing: float                  # radians, 0 = facing the robot
    distance0: float               # initial robot-person distance, metres
    stroke: tuple[float, float]    # gesture stroke, seconds on the trial clock
    duration: float                # length of the participant's recording, seconds


class Backend(Protocol):
    """Where a trial's perception and robot come from: trace replay or the MuJoCo world."""

    classes: tuple[str, ...]
    fps: float
    window: int
    num_trials: int
    sensing: str

    def begin(self, index: int, rng: np.random.Generator) -> TrialInfo:
        """Set up trial ``index`` (robot at the start, perception reset) at trial time 0."""

    def perceive(self) -> tuple[tuple[PersonState, ...], int | None, list[Prediction]]:
        """(people, target track id, predictions made this frame) at the current frame."""

    def execute(self, command: Command) -> None:
        """Send a command to the robot."""

    def robot_state(self) -> RobotState:
        """The robot's state now."""

    def advance(self) -> None:
        """Advance one camera frame."""

    def true_distance(self) -> float:
        """Ground-truth robot-person distance, metres."""

    def contacts(self) -> int:
        """Robot-person contacts so far in this trial."""

    def camera_image(self) -> np.ndarray | None:
        """The robot camera's latest RGB image, or None when the backend has none."""

    def close(self) -> None:
        """Release resources; idempotent."""


@dataclass
class TrialState:
    """Bookkeeping of the running trial."""

    info: TrialInfo
    expected: Behavior
    frame: int = 0
    actions: list[tuple[float, Behavior]] = field(default_factory=list)
    first: Behavior | None = None
    first_t: float = math.nan
    first_done_t: float = math.nan
    first_completed: bool = False
    interrupted: bool = False           # another command cut the first behaviour short
    min_distance: float = math.inf
    windows: list[WindowScore] = field(default_factory=list)
    violations: list[str] = field(default_factory=list)
    last_action_t: float = -math.inf
    ended: bool = False
    reward: float = 0.0
    outcome: str = ""


class Session:
    """Runs trials on a backend and scores them with a ``RewardConfig``."""

    def __init__(self, backend: Backend, reward: RewardConfig = RewardConfig(),
                 timing: TrialConfig = TrialConfig()):
        self.backend = backend
        self.reward = reward
        self.timing = timing
        self.social_distance = SOCIAL_DISTANCE_M
        self.trial: TrialState | None = None
        self.people: tuple[PersonState, ...] = ()
        self.target: int | None = None

    # --- trial lifecycle ----------------------------------------------------------------------

    def begin(self, index: int, rng: np.random.Generator) -> TrialInfo:
        """Start trial ``index``."""
        info = self.backend.begin(index, rng)
        facing_robot = abs(math.remainder(info.facing, 2 * math.pi)) < math.pi / 2
        self.trial = TrialState(info=info, expected=expected_behavior(info.gesture, facing_robot))
        self._sense(check=False)   # a person placed inside the social distance is the scene's doing
        return info

    @property
    def t(self) -> float:
        """Trial clock, seconds."""
        return self.trial.frame / self.backend.fps

    @property
    def armed(self) -> bool:
        """Whether the controller may act now (``TrialConfig.arm_at_onset``: from the stroke's start)."""
        return not getattr(self.timing, "arm_at_onset", False) or self.t >= self.trial.info.stroke[0]

    def _view(self) -> tuple[PersonState, ...]:
        """People as the armed controller sees them: lead-in windows withheld, as scenarios.trial does."""
        if not getattr(self.timing, "arm_at_onset", False):
            return self.people
        return armed_view(self.people, self.trial.info.stroke[0], self.backend.fps, self.backend.window)

    def observation(self) -> GreeterObservation:
        """What a greeter policy sees now."""
        return GreeterObservation(t=self.t, people=self._view(), target=self.target,
                                  robot=self.backend.robot_state(), last_action_t=self.trial.last_action_t)

    def target_person(self) -> PersonState | None:
        """The focused person now, as the controller sees them, or None."""
        for p in self._view():
            if p.track_id == self.target:
                return p
        return None

    # --- acting -------------------------------------------------------------------------------

    def command(self, command: Command | None) -> float:
        """Send a command to the robot; returns the reward it earned now."""
        tr = self.trial
        if command is None or tr.ended or Behavior(command.behavior) is Behavior.NONE or not self.armed:
            return 0.0
        behavior = Behavior(command.behavior)
        if behavior in APPROACHING_BEHAVIORS and not command.stop_at >= SOCIAL_DISTANCE_M:
            command = Command(behavior, command.t, command.track_id, command.target_distance,
                              SOCIAL_DISTANCE_M, command.reason)
        self.backend.execute(command)
        if tr.first is not None and math.isnan(tr.first_done_t):
            tr.interrupted = True
        tr.actions.append((self.t, behavior))
        tr.last_action_t = self.t
        if tr.first is None:
            tr.first, tr.first_t = behavior, self.t
        if behavior in APPROACHING_BEHAVIORS and tr.info.gesture == "stop":
            return self._violation("stop_approach", self.reward.stop_approach)
        return 0.0

    def tick(self) -> float:
        """Advance one frame; returns the reward earned in it."""
        tr = self.trial
        if tr.ended:
            return 0.0
        self.backend.advance()
        tr.frame += 1
        reward = self._sense()
        if tr.ended:
            return reward
        now, timing = self.t, self.timing
        if tr.first is not None and math.isnan(tr.first_done_t):
            state = self.backend.robot_state()
            if not state.busy and not state.moving:
                tr.first_done_t = now
                tr.first_completed = not tr.interrupted and (
                    tr.first not in APPROACHING_BEHAVIORS or tr.min_distance >= self.social_distance)
        if ((not math.isnan(tr.first_done_t) and now - tr.first_done_t >= timing.settle_s)
                or (tr.first is not None and now - tr.first_t > timing.action_timeout_s)
                or (tr.first is None and now > max(tr.info.stroke[1] + timing.decision_timeout_s,
                                                   tr.info.duration))
                or now > timing.max_duration_s):
            reward += self._end()
        return reward

    # --- internals ----------------------------------------------------------------------------

    def _sense(self, check: bool = True) -> float:
        tr = self.trial
        self.people, self.target, predictions = self.backend.perceive()
        lag = (self.backend.window - 1) / self.backend.fps
        for p in predictions:
            if p.track_id == self.target or self.target is None:
                tr.windows.append(WindowScore(p.t - lag, p.t, p.fused, p.classes))
        d = self.backend.true_distance()
        if math.isfinite(d):
            tr.min_distance = min(tr.min_distance, d)
            if check and d < self.social_distance and "too_close" not in tr.violations and not tr.ended:
                return self._violation("too_close", self.reward.too_close)
        return 0.0

    def _violation(self, name: str, penalty: float) -> float:
        tr = self.trial
        tr.violations.append(name)
        if self.reward.terminate_on_violation:
            tr.ended, tr.outcome = True, name
        return self._earn(penalty)

    def _earn(self, reward: float) -> float:
        self.trial.reward += reward
        return reward

    def _end(self) -> float:
        tr = self.trial
        if tr.ended:
            return 0.0
        tr.ended = True
        latency = tr.first_t - tr.info.stroke[0] if tr.first is not None else math.nan
        reward, outcome = outcome_reward(self.reward, tr.expected, tr.first, tr.first_completed, latency)
        tr.outcome = tr.outcome or outcome
        return self._earn(reward)

    def record(self) -> TrialRecord:
        """The P5 record of the current trial (call once it has ended)."""
        tr = self.trial
        info = tr.info
        return score_trial(
            trial=info.index, participant=info.participant, gesture=info.gesture, take=info.take,
            distance_m=info.distance0, facing=info.facing, stroke=info.stroke, windows=tr.windows,
            actions=tr.actions, first_action_completed=tr.first_completed,
            min_distance_m=tr.min_distance if math.isfinite(tr.min_distance) else math.nan,
            contacts=self.backend.contacts(), dropped_frames=0, duration_s=self.t,
            sensing=self.backend.sensing,
        )


def run_policy_trials(session: Session, policy, indices: Sequence[int], rng: np.random.Generator,
                      decide_every: int = 1) -> tuple[float, list[TrialRecord]]:
    """Run ``policy`` (sg Policy) over the given trials; (total reward, one record per trial)."""
    total, records = 0.0, []
    for index in indices:
        session.begin(int(index), rng)
        policy.reset()
        while not session.trial.ended:
            if session.trial.frame % decide_every == 0 and session.armed:
                total += session.command(policy.decide(session.observation(), session.t))
            total += session.tick()
        records.append(session.record())
    return total, records
