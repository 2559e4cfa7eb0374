"""One closed-loop greeter trial: a participant in front of the G1 performs one gesture.

Per frame: ``camera.read -> PerceptionStack.step -> policy.decide -> robot.execute ->
world.step``, plus ``miner.add_frame`` / ``miner.observe`` when a miner is given. The trial
ends when the robot has acted and finished its behaviour, or when no action came within the
decision timeout after the gesture's stroke, or at the hard time limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Callable, Protocol, Sequence

import numpy as np

from scenarios.metrics import TrialRecord, WindowScore, score_trial
from sg.control import make_observation
from sg.perception.interfaces import Camera
from sg.robot import SOCIAL_DISTANCE_M
from sg.types import APPROACHING_BEHAVIORS, Behavior, Command, Frame
from sim.motion.recording import Recording
from sim.world import PersonSpec


@dataclass(frozen=True)
class TrialConfig:
    """Timing and placement of a trial (PROTOCOLS.md P5)."""

    distance_range_m: tuple[float, float] = (2.0, 2.5)  # participant placement, robot base to person
    decision_timeout_s: float = 1.5   # after the stroke ends, how long to wait for a first action
    action_timeout_s: float = 12.0    # after the first action, how long it may take to finish
    settle_s: float = 0.2             # observe a little after the behaviour finished
    max_duration_s: float = 30.0      # hard limit of one trial, sim seconds
    # The controller is armed at the gesture's onset, as an operator starts each live trial:
    # perception runs from the first frame (full windows, settled face presence), but evidence
    # from windows that began before the onset (the idle lead-in) is withheld from the policy,
    # so a facing participant's lead-in idle is not answered as if it were the trial's gesture.
    arm_at_onset: bool = True

    def __post_init__(self):
        lo, hi = self.distance_range_m
        if not (SOCIAL_DISTANCE_M < lo <= hi):
            raise ValueError(f"TrialConfig.distance_range_m must satisfy {SOCIAL_DISTANCE_M} < lo <= hi, got {self.distance_range_m}")
        for name in ("decision_timeout_s", "action_timeout_s", "max_duration_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"TrialConfig.{name} must be > 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class TrialSpec:
    """What one trial replays and where: everything needed to rerun it bit for bit."""

    index: int
    participant: str
    gesture: str
    take: int
    recording: Recording
    seed: int
    distance_m: float | None = None   # None: drawn from TrialConfig.distance_range_m with the seed
    bearing: float = 0.0              # radians, 0 = straight ahead of the robot
    facing: float = 0.0               # radians, 0 = facing the robot


class TrialObserver(Protocol):
    """Receives every frame of a trial (rerun recording, video, tests)."""

    def begin_trial(self, spec: TrialSpec, world: Any) -> None:
        """Called after the world is reset, before the first frame."""

    def on_frame(self, world: Any, frame: Frame | None, output: Any, command: Command | None) -> None:
        """``frame``/``output`` are None for a dropped frame; ``command`` is what was executed."""

    def end_trial(self, record: TrialRecord) -> None:
        """Called with the scored trial."""


def stroke_span(recording: Recording) -> tuple[float, float]:
    """(start, end) seconds of the gesture strokes; the whole recording when it has none."""
    phases = np.asarray(recording.phases, dtype=np.float64).reshape(-1, 2)
    if phases.size == 0:
        return 0.0, float(recording.duration)
    return float(phases[:, 0].min()), float(phases[:, 1].max())


def placement(spec: TrialSpec, config: TrialConfig) -> float:
    """The participant's starting distance: the spec's, or drawn from the trial seed."""
    if spec.distance_m is not None:
        return float(spec.distance_m)
    rng = np.random.default_rng([spec.seed, 7919])
    return float(rng.uniform(*config.distance_range_m))


def armed_view(people, arm_t: float, fps: float, window: int = 16) -> tuple:
    """People as an armed controller sees them: predictions from windows begun before ``arm_t`` withheld.

    A stop is never withheld (stop always wins): arming only keeps the lead-in from inviting an action.
    """
    out = []
    for p in people:
        pred = p.prediction
        if pred is not None and pred.label != "stop" and pred.t - (window - 1) / fps < arm_t - 1e-9:
            p = replace(p, prediction=None, confident_label="stop" if p.confident_label == "stop" else None)
        out.append(p)
    return tuple(out)


def _window_span(window, fps: float) -> tuple[float, float]:
    t_len = window.body.shape[0]
    return float(window.t_end - (t_len - 1) / fps), float(window.t_end)


def run_trial(
    world: Any,
    stack: Any,
    policy: Any,
    spec: TrialSpec,
    config: TrialConfig = TrialConfig(),
    *,
    camera: Camera | None = None,
    miner: Any = None,
    observers: Sequence[TrialObserver] = (),
    sensing: str = "rendered",
) -> TrialRecord:
    """Run one trial to its end and score it; ``camera`` overrides ``world.camera`` (fault injection)."""
    distance = placement(spec, config)
    world.reset([PersonSpec(recording=spec.recording, distance=distance, bearing=spec.bearing, facing=spec.facing)],
                seed=spec.seed)
    stack.reset()
    policy.reset()
    cam = camera if camera is not None else world.camera
    fps = float(getattr(getattr(world, "config", None), "fps", 30.0))
    t0 = float(world.t)
    stroke = stroke_span(spec.recording)
    window_len = int(getattr(getattr(getattr(stack, "config", None), "windows", None), "window", 16))
    for obs in observers:
        obs.begin_trial(spec, world)

    windows: list[WindowScore] = []
    actions: list[tuple[float, Behavior]] = []
    last_action_t = -math.inf
    first_done = False
    interrupted = False
    first_done_t = math.nan
    dropped = 0
    min_distance = float(world.person_distance(0))
    error = ""

    while True:
        now = float(world.t) - t0
        try:
            frame = cam.read()
        except TimeoutError:
            frame = None
            dropped += 1
        command = None
        output = None
        if frame is not None:
            output = stack.step(frame)
            if miner is not None:
                miner.add_frame(frame)
            target = output.target
            for window, prediction in zip(output.windows, output.predictions):
                if miner is not None:
                    miner.observe(window, prediction)
                if target is None or prediction.track_id == target:
                    start, end = _window_span(window, fps)
                    windows.append(WindowScore(start - t0, end - t0, np.asarray(prediction.fused), tuple(prediction.classes)))
            command = None
            if config.arm_at_onset is False or now >= stroke[0]:
                people = armed_view(output.people, t0 + stroke[0], fps, window_len) if config.arm_at_onset else output.people
                observation = make_observation(replace(output, people=people), world.robot.state(), last_action_t)
                command = policy.decide(observation, float(world.t))
            if command is not None and command.behavior is not Behavior.NONE:
                world.robot.execute(command)
                actions.append((now, command.behavior))
                last_action_t = float(world.t)
        for obs in observers:
            obs.on_frame(world, frame, output, command)
        world.step()
        min_distance = min(min_distance, float(world.person_distance(0)))
        now = float(world.t) - t0

        if actions and not first_done:
            if len(actions) > 1:
                interrupted = True   # another command (e.g. a safety HALT) cut the first behaviour short
            state = world.robot.state()
            if not state.busy and not state.moving:
                first_done = True
                first_done_t = now
        if first_done and now - first_done_t >= config.settle_s:
            break
        if actions and now - actions[0][0] > config.action_timeout_s:
            break
        if not actions and now > max(stroke[1] + config.decision_timeout_s, spec.recording.duration):
            break
        if now > config.max_duration_s:
            error = f"trial hit the {config.max_duration_s:.0f} s limit"
            break

    segments = 0
    if miner is not None:
        miner.flush(float(world.t))
        segments = len(getattr(miner, "records", ()))
    completed = first_done and not interrupted and (actions[0][1] not in APPROACHING_BEHAVIORS or min_distance >= SOCIAL_DISTANCE_M)
    record = score_trial(
        trial=spec.index, participant=spec.participant, gesture=spec.gesture, take=spec.take,
        distance_m=distance, facing=spec.facing, stroke=stroke, windows=windows, actions=actions,
        first_action_completed=completed, min_distance_m=min_distance, contacts=int(world.contacts()),
        dropped_frames=dropped, duration_s=float(world.t) - t0, sensing=sensing, error=error,
        segments_mined=segments,
    )
    for obs in observers:
        obs.end_trial(record)
    return record


class CheckpointMissing(ValueError):
    """The recognizer checkpoint is missing or cannot be used by this code."""


def load_recognizer(path: str, backend: str = "torch"):
    """The recognizer from ``path`` (backend torch, onnx or auto), or a CheckpointMissing that says what to do."""
    from pathlib import Path

    from sg.recognizer import Recognizer

    p = Path(path)
    if not p.is_file():
        raise CheckpointMissing(
            f"checkpoint {p}: file not found. The shipped default model lives at "
            "assets/models/default.safetensors (with its .json metadata); pass --checkpoint PATH to use another.")
    try:
        return Recognizer.from_checkpoint(p, backend=backend)
    except ValueError as e:  # CheckpointError and friends already name the file and field
        raise CheckpointMissing(f"checkpoint {p} cannot be used: {e}") from e


@dataclass
class ClosedLoop:
    """A world, a perception stack and a policy wired together; reused across trials."""

    world: Any
    stack: Any
    policy: Any
    recognizer: Any
    sensing: str = "rendered"
    miner_factory: Callable[[TrialSpec], Any] | None = None   # a fresh SegmentMiner per trial
    camera: Camera | None = None
    on_close: Callable[[], None] | None = None

    def run(self, spec: TrialSpec, config: TrialConfig = TrialConfig(), observers: Sequence[TrialObserver] = ()) -> TrialRecord:
        """Run one trial in this loop."""
        miner = self.miner_factory(spec) if self.miner_factory is not None else None
        try:
            return run_trial(self.world, self.stack, self.policy, spec, config, camera=self.camera,
                             miner=miner, observers=observers, sensing=self.sensing)
        finally:
            if miner is not None:
                miner.close()

    def close(self) -> None:
        """Release the world (renderer) and whatever the miners wrote into."""
        self.world.close()
        if self.on_close is not None:
            self.on_close()


def make_closed_loop(
    recognizer: Any,
    *,
    sensing: str = "rendered",
    policy_params: Any = None,
    world_seed: int = 0,
    miner_factory: Callable[[TrialSpec], Any] | None = None,
    on_close: Callable[[], None] | None = None,
    detector_wrapper=None,
    tracker_wrapper=None,
    pose_wrapper=None,
    camera_wrapper=None,
) -> ClosedLoop:
    """Build the G1 world, the perception stack and the conservative policy for ``recognizer``.

    The wrappers (each ``component -> component``) let callers inject faults at one edge of the
    stack without touching the others.
    """
    from policies.conservative import ConservativeParams, ConservativePolicy
    from sg.perception.stack import PerceptionStack
    from sg.perception.tracking import BotSortTracker
    from sim.world import World, WorldConfig

    world = World(WorldConfig(sensing=sensing), seed=world_seed)
    ident = lambda c: c
    detector = (detector_wrapper or ident)(world.detector)
    tracker = (tracker_wrapper or ident)(BotSortTracker())
    pose = (pose_wrapper or ident)(world.pose_estimator)
    camera = camera_wrapper(world.camera) if camera_wrapper is not None else None
    stack = PerceptionStack(detector, tracker, pose, recognizer)
    policy = ConservativePolicy(policy_params if policy_params is not None else ConservativeParams())
    return ClosedLoop(world=world, stack=stack, policy=policy, recognizer=recognizer, sensing=sensing,
                      miner_factory=miner_factory, camera=camera, on_close=on_close)
