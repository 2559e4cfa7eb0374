"""One greeter trial at a time, frame by frame: the robot's loop over a backend (fast or full mode).

Each frame is one pass of ``sg.runtime.loop.GreeterLoop`` (camera -> perception -> robot -> policy ->
robot), then the backend advances one camera frame. The backend supplies the loop's edges (a
camera, a perception, the G1 backend) and the ground truth only the scorer reads; the policy is
the environment's agent (``AgentPolicy``) or the conservative policy (``run_policy_trials``).
Nothing of the trial reaches the loop: no phases, labels or true distances.

The trial is scored by ``scenarios.trial.TrialScorer`` and ends by the rules of
``scenarios.trial.run_trial`` (the P5 trial of ``scenarios.greeter``), so a policy tuned here is
judged the same way there: it ends once the gesture is over and the first behaviour has finished
(plus ``settle_s``), ``action_timeout_s`` after the first action, or, with no action,
``decision_timeout_s`` after the stroke ends (not before the recording ends). The session adds
the reward (``RewardConfig``) and its safety violations: an approaching behaviour started in a
``stop`` trial, and the true robot-person distance falling below the social distance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np

from scenarios.env.reward import RewardConfig, outcome_reward
from scenarios.metrics import TrialRecord, expected_behavior, score_trial
from scenarios.trial import TrialConfig, TrialScorer, trial_end
from sg.control import GreeterObservation, PersonState
from sg.control.safety import SOCIAL_DISTANCE_M
from sg.core.interfaces import Camera, LoopObserver, Perception, Robot
from sg.core.types import APPROACHING_BEHAVIORS, Behavior, Command, RobotState
from sg.runtime.loop import GreeterLoop, LoopStep


@dataclass(frozen=True)
class TrialInfo:
    """Ground truth of one trial (for the scorer only)."""

    index: int
    gesture: str
    participant: str
    take: int
    facing: float                  # radians, 0 = facing the robot
    distance0: float               # initial robot-person distance, metres
    stroke: tuple[float, float]    # gesture stroke, seconds on the trial clock
    onset: float                   # when the gesture begins to move, seconds
    end: float                     # when the gesture is over (end of its retraction), seconds
    duration: float                # length of the participant's recording, seconds


class Backend(Protocol):
    """Where a trial's loop edges and ground truth come from: trace replay or the MuJoCo world."""

    classes: tuple[str, ...]
    fps: float
    window: int
    num_trials: int
    sensing: str
    camera: Camera
    perception: Perception
    robot: Robot
    images: bool                   # whether the camera's frames are images worth rendering

    @property
    def t(self) -> float:
        """The trial clock, seconds."""

    def begin(self, index: int, rng: np.random.Generator) -> TrialInfo:
        """Set up trial ``index`` at trial time 0."""

    def advance(self) -> None:
        """Advance one camera frame (after the loop's pass)."""

    def person_distance(self, i: int) -> float:
        """Scorer only: ground-truth distance from the robot to person ``i``, metres."""

    def person_for_box(self, xyxy: np.ndarray) -> int | None:
        """Scorer only: the person an image box covers now."""

    def contacts(self) -> int:
        """Robot-person contacts so far in this trial."""

    def set_face_hysteresis(self, on: float, off: float) -> None:
        """Perceive face presence with other thresholds from the next trial on."""

    def close(self) -> None:
        """Release resources; idempotent."""


class AgentPolicy:
    """``Greeter-v0``'s policy: the behaviour the agent chose, sent once at the next frame toward the focused person.

    With nothing chosen it never acts (the robot of a trace recording).
    """

    def __init__(self):
        self.pending: Behavior | None = None

    def choose(self, behavior: Behavior) -> None:
        """Send ``behavior`` at the next frame (NONE: nothing)."""
        self.pending = behavior

    def decide(self, obs: GreeterObservation, now: float) -> Command | None:
        """The chosen behaviour toward the focused person, once."""
        behavior, self.pending = self.pending, None
        if behavior is None or behavior is Behavior.NONE:
            return None
        p = obs.target_person
        return Command(behavior, now, p.track_id if p else None, p.distance if p else math.nan,
                       stop_at=SOCIAL_DISTANCE_M, reason="agent")

    def reset(self) -> None:
        """Forget the choice."""
        self.pending = None


@dataclass
class TrialState:
    """Bookkeeping of the running trial."""

    info: TrialInfo
    expected: Behavior
    scorer: TrialScorer
    threshold: float               # the policy's behaviour threshold (the record's failure cause)
    frame: int = 0
    violations: list[str] = field(default_factory=list)
    ended: bool = False
    error: str = ""
    reward: float = 0.0
    outcome: str = ""

    @property
    def first(self) -> Behavior | None:
        """The first executed behaviour, or None."""
        return self.scorer.actions[0][1] if self.scorer.actions else None

    @property
    def first_t(self) -> float:
        """When the first behaviour was commanded (trial clock), nan for none."""
        return self.scorer.actions[0][0] if self.scorer.actions else math.nan


class Session:
    """Runs trials on a backend and scores them with a ``RewardConfig``."""

    def __init__(self, backend: Backend, reward: RewardConfig = RewardConfig(),
                 timing: TrialConfig = TrialConfig()):
        self.backend = backend
        self.reward = reward
        self.timing = timing
        self.trial: TrialState | None = None
        self.loop: GreeterLoop | None = None
        self.step: LoopStep | None = None
        self.people: tuple[PersonState, ...] = ()
        self.target: int | None = None

    # --- trial lifecycle ----------------------------------------------------------------------

    def begin(self, index: int, rng: np.random.Generator, policy,
              observers: Sequence[LoopObserver] = ()) -> TrialInfo:
        """Start trial ``index`` with ``policy`` (an ``sg.control.Policy``) in the robot's loop."""
        b = self.backend
        info = b.begin(index, rng)
        self.loop = GreeterLoop(b.camera, b.perception, policy, b.robot, observers=observers, clock=lambda: b.t)
        self.loop.reset(b.t)
        facing_robot = abs(math.remainder(info.facing, 2 * math.pi)) < math.pi / 2
        threshold = float(getattr(getattr(policy, "params", None), "threshold", 0.7))
        self.trial = TrialState(info=info, expected=expected_behavior(info.gesture, facing_robot),
                                scorer=TrialScorer(b, b.fps, b.window), threshold=threshold)
        self.step, self.people, self.target = None, (), None
        return info

    @property
    def t(self) -> float:
        """Trial clock, seconds."""
        return float(self.backend.t)

    def robot_state(self) -> RobotState:
        """The robot's state now."""
        return self.backend.robot.state()

    def target_person(self) -> PersonState | None:
        """The focused person as the loop last perceived them, or None."""
        return next((p for p in self.people if p.track_id == self.target), None)

    def camera_image(self) -> np.ndarray | None:
        """The camera frame of the last pass (a copy), or None when the backend has no images."""
        if not self.backend.images or self.step is None or self.step.frame is None:
            return None
        return self.step.frame.rgb.copy()

    # --- one frame ----------------------------------------------------------------------------

    def tick(self) -> float:
        """One pass of the loop, then one frame of the backend; returns the reward earned in it."""
        tr = self.trial
        if tr.ended:
            return 0.0
        step = self.step = self.loop.step()
        tr.scorer.on_step(step, 0.0)
        if step.output is not None:
            self.people, self.target = tuple(step.output.people), step.output.target
        reward = 0.0
        if step.command is not None and step.command.behavior in APPROACHING_BEHAVIORS and tr.info.gesture == "stop":
            reward += self._violation("stop_approach", self.reward.stop_approach)
        self.backend.advance()
        tr.frame += 1
        now = self.t
        tr.scorer.after_world_step(self.robot_state(), now)
        if (not tr.ended and "too_close" not in tr.violations
                and self.backend.person_distance(0) < SOCIAL_DISTANCE_M):
            reward += self._violation("too_close", self.reward.too_close)
        if not tr.ended and self._over(now):
            reward += self._end()
        return reward

    def _over(self, now: float) -> bool:
        """The end rules of ``scenarios.trial.run_trial``."""
        tr = self.trial
        end = trial_end(tr.scorer, now, self.timing, stroke_end=tr.info.stroke[1], duration=tr.info.duration,
                        gesture_over=tr.info.end + self.backend.window / self.backend.fps)
        if end:
            tr.error = end
        return end is not None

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
        tr.ended = True
        latency = tr.first_t - tr.info.onset
        reward, outcome = outcome_reward(self.reward, tr.expected, tr.first, tr.scorer.first_completed, latency)
        tr.outcome = tr.outcome or outcome
        return self._earn(reward)

    def record(self) -> TrialRecord:
        """The P5 record of the current trial (call once it has ended)."""
        tr = self.trial
        info, scorer = tr.info, tr.scorer
        return score_trial(
            trial=info.index, participant=info.participant, gesture=info.gesture, take=info.take,
            distance_m=info.distance0, facing=info.facing, stroke=info.stroke, onset=info.onset,
            windows=scorer.windows, actions=scorer.actions, first_action_completed=scorer.first_completed,
            min_distance_m=scorer.min_distance, contacts=self.backend.contacts(), dropped_frames=scorer.dropped,
            duration_s=self.t, sensing=self.backend.sensing, threshold=tr.threshold, error=tr.error,
        )


def run_policy_trials(session: Session, policy, indices: Sequence[int],
                      rng: np.random.Generator) -> tuple[float, list[TrialRecord]]:
    """Run ``policy`` (an ``sg.control.Policy``) over the given trials; (total reward, one record per trial)."""
    total, records = 0.0, []
    for index in indices:
        session.begin(int(index), rng, policy)
        while not session.trial.ended:
            total += session.tick()
        records.append(session.record())
    return total, records
