"""One closed-loop greeter trial: a participant in front of the G1 idles, then performs one gesture.

The robot runs ``sg.runtime.loop.GreeterLoop`` from the first frame and knows nothing of the trial: no
phases, label, participant id or true position reach it. Per frame the trial runs one pass of the
loop, then advances the world. Only the ``TrialScorer`` reads ground truth (the recording's
phases, the true robot-person distance, which track was the participant), from outside the loop.

The trial ends once the gesture is over and the robot's first behaviour has finished (plus
``settle_s``), ``action_timeout_s`` after the first action, ``decision_timeout_s`` after the stroke
when nothing was done, or at the hard limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Callable, Mapping, Protocol, Sequence

import numpy as np

from scenarios.metrics import TrialRecord, WindowScore, score_trial
from sg.control.safety import SOCIAL_DISTANCE_M
from sg.core.interfaces import Camera
from sg.core.types import ALL_CLASSES, APPROACHING_BEHAVIORS, Behavior, Command, Frame
from sg.runtime.backends import BackendConfig, BuildContext, build_parts
from sg.runtime.loop import GreeterLoop, LoopStep
from sim.motion.recording import Recording
from sim.sensors import sensing_unavailable
from sim.world import PersonSpec, WorldConfig


class ProtocolError(ValueError):
    """A bad protocol option or input file, with a message naming it."""


def check_sensing(sensing: str) -> None:
    """Raise ProtocolError unless this install can run ``sensing`` (before any trial, not once per trial)."""
    reason = sensing_unavailable(sensing)
    if reason is not None:
        raise ProtocolError(f"--{reason}")


def trial_seed(seed: int, index: int) -> int:
    """The seed of trial ``index``: independent of worker count and of the other trials."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def _check_range(name: str, value: tuple[float, float]) -> None:
    lo, hi = value
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise ValueError(f"{name} must be finite with lo <= hi, got {value}")


@dataclass(frozen=True)
class BystanderConfig:
    """Someone else in the scene, placed anew each trial (docs/scenarios.md); angles in radians."""

    distance_range_m: tuple[float, float]
    bearing_range_rad: tuple[float, float] = (0.0, 0.0)   # 0 = straight ahead of the robot
    facing_range_rad: tuple[float, float] = (0.0, 0.0)    # 0 = facing the robot
    activity: str = "idle"            # "idle", or a gesture they perform once after a drawn lead-in

    def __post_init__(self):
        lo, hi = self.distance_range_m
        if not (SOCIAL_DISTANCE_M < lo <= hi <= 30.0):
            raise ValueError(f"BystanderConfig.distance_range_m must satisfy {SOCIAL_DISTANCE_M} < lo <= hi <= 30, "
                             f"got {self.distance_range_m}")
        _check_range("BystanderConfig.bearing_range_rad", self.bearing_range_rad)
        _check_range("BystanderConfig.facing_range_rad", self.facing_range_rad)
        if self.activity != "idle" and self.activity not in ALL_CLASSES:
            raise ValueError(f"BystanderConfig.activity: {self.activity!r} is not idle or one of {', '.join(ALL_CLASSES)}")


@dataclass(frozen=True)
class TrialConfig:
    """Timing and placement of a trial (docs/protocols.md, P5; the conditions of docs/scenarios.md)."""

    distance_range_m: tuple[float, float] = (2.0, 2.5)  # participant placement, robot base to person
    bearing_range_rad: tuple[float, float] = (0.0, 0.0)  # participant bearing, 0 = straight ahead, drawn per trial
    facing_range_rad: tuple[float, float] = (0.0, 0.0)   # participant heading, 0 = facing the robot, drawn per trial
    walk_in: bool = False             # the participant walks into place before the recording starts
    bystanders: tuple[BystanderConfig, ...] = ()         # other people in the scene, placed per trial
    lead_in_range_s: tuple[float, float] = (0.5, 3.0)   # idle before the gesture, drawn per generated trial
    # After the stroke ends, how long to wait for a first action: the participant keeps standing
    # there, and engaging a facing, idling person takes the policy's engage dwell (3.5 s).
    decision_timeout_s: float = 3.0
    action_timeout_s: float = 12.0    # after the first action, how long it may take to finish
    settle_s: float = 0.2             # observe a little after the behaviour finished
    max_duration_s: float = 30.0      # hard limit of one trial, sim seconds

    def __post_init__(self):
        lo, hi = self.distance_range_m
        if not (SOCIAL_DISTANCE_M < lo <= hi):
            raise ValueError(f"TrialConfig.distance_range_m must satisfy {SOCIAL_DISTANCE_M} < lo <= hi, got {self.distance_range_m}")
        _check_range("TrialConfig.bearing_range_rad", self.bearing_range_rad)
        _check_range("TrialConfig.facing_range_rad", self.facing_range_rad)
        lo, hi = self.lead_in_range_s
        if not (0.0 <= lo <= hi):
            raise ValueError(f"TrialConfig.lead_in_range_s must satisfy 0 <= lo <= hi, got {self.lead_in_range_s}")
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
    bystanders: tuple = ()            # more people in the scene (sim.world.PersonSpec), after the participant
    walk_in: bool = False             # the participant walks into place first (sim.world.PersonSpec.walk_in)
    faults: Any = None                # the scenarios.faults.plan.FaultPlan a loop with a fault hub runs; None: none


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


def _segment(recording: Recording, name: str) -> tuple[float, float] | None:
    segments = (getattr(recording, "meta", None) or {}).get("segments")
    span = segments.get(name) if isinstance(segments, dict) else None
    if isinstance(span, (list, tuple)) and len(span) == 2:
        try:
            a, b = float(span[0]), float(span[1])
        except (TypeError, ValueError):
            return None
        if math.isfinite(a) and math.isfinite(b):
            return a, b
    return None


def gesture_onset(recording: Recording) -> float:
    """When the gesture begins to move (its onset segment), else its stroke start."""
    onset = _segment(recording, "onset")
    return onset[0] if onset is not None else stroke_span(recording)[0]


def gesture_end(recording: Recording) -> float:
    """When the gesture is over (the end of its retraction), else its stroke end."""
    retraction = _segment(recording, "retraction")
    return retraction[1] if retraction is not None else stroke_span(recording)[1]


def placement(spec: TrialSpec, config: TrialConfig) -> float:
    """The participant's starting distance: the spec's, or drawn from the trial seed."""
    if spec.distance_m is not None:
        return float(spec.distance_m)
    rng = np.random.default_rng([spec.seed, 7919])
    return float(rng.uniform(*config.distance_range_m))


def lead_in(seed: int, config: TrialConfig) -> float:
    """The idle lead-in of a generated trial, drawn from its seed (independent of its placement)."""
    rng = np.random.default_rng([seed, 104729])
    return float(rng.uniform(*config.lead_in_range_s))


def orientation(seed: int, config: TrialConfig) -> tuple[float, float]:
    """The participant's (bearing, facing) in radians, drawn from the trial seed (independent of the other draws)."""
    rng = np.random.default_rng([seed, 7927])
    return float(rng.uniform(*config.bearing_range_rad)), float(rng.uniform(*config.facing_range_rad))


MIN_SPACING_M = 0.7     # people stand at least this far apart (mid-hip to mid-hip), so no two avatars overlap
_PLACEMENT_DRAWS = 200


def _xy(distance: float, bearing: float) -> np.ndarray:
    return distance * np.array([math.cos(bearing), math.sin(bearing)])


def _others(spec: TrialSpec, people: Sequence[Any], what: str) -> list:
    """The pool's people other than the participant (all of them for a participant from outside the pool)."""
    others = [p for p in people if p.participant_id != spec.participant] or list(people)
    if not others:
        raise ProtocolError(f"{what}: no participant pool to draw the other people from")
    return others


def draw_bystanders(spec: TrialSpec, config: TrialConfig, people: Sequence[Any]) -> tuple[PersonSpec, ...]:
    """The trial's other people (``config.bystanders``), placed from its seed at least MIN_SPACING_M from everyone.

    They are the pool's people other than the participant, taken in turn from the trial's index;
    each stays in the scene until the trial's hard limit (``max_duration_s``).
    """
    from sim.motion.gestures import perform
    from sim.motion.transitions import idle

    if not config.bystanders:
        return ()
    others = _others(spec, people, "bystanders")
    rng = np.random.default_rng([spec.seed, 7949])
    placed = [_xy(placement(spec, config), spec.bearing)]
    out = []
    for k, b in enumerate(config.bystanders):
        for _ in range(_PLACEMENT_DRAWS):
            distance, bearing = float(rng.uniform(*b.distance_range_m)), float(rng.uniform(*b.bearing_range_rad))
            if all(np.linalg.norm(_xy(distance, bearing) - xy) >= MIN_SPACING_M for xy in placed):
                break
        else:
            raise ProtocolError(
                f"bystanders[{k}]: no place {MIN_SPACING_M} m from everyone else at distance "
                f"{b.distance_range_m[0]}-{b.distance_range_m[1]} m, bearing {math.degrees(b.bearing_range_rad[0]):.0f} "
                f"to {math.degrees(b.bearing_range_rad[1]):.0f} deg after {_PLACEMENT_DRAWS} draws")
        placed.append(_xy(distance, bearing))
        facing = float(rng.uniform(*b.facing_range_rad))
        person = others[(spec.index + k) % len(others)]
        if b.activity == "idle":
            recording = idle(person, config.max_duration_s, take=spec.index)
        else:
            recording = perform(person, b.activity, spec.index, lead_in_s=float(rng.uniform(*config.lead_in_range_s)),
                                tail_s=config.max_duration_s, jitter_lead_in=False)
        out.append(PersonSpec(recording, distance=distance, bearing=bearing, facing=facing))
    return tuple(out)


def with_conditions(spec: TrialSpec, config: TrialConfig, faults: Mapping[str, Mapping] | None = None,
                    people: Sequence[Any] = ()) -> TrialSpec:
    """The trial under ``config``'s conditions and the named faults (docs/scenarios.md), all drawn from its seed.

    Sets the participant's bearing, facing and walk-in, applies the motion faults to the recording
    (as the fault campaign does), places the bystanders (from ``people``, a participant pool) and
    attaches the trial's ``FaultPlan``. Without conditions or faults the trial is unchanged.
    """
    from scenarios.faults import injectors
    from scenarios.faults.plan import FaultPlan

    bearing, facing = orientation(spec.seed, config)
    spec = replace(spec, bearing=bearing, facing=facing, walk_in=config.walk_in)
    if not faults:
        return replace(spec, bystanders=draw_bystanders(spec, config, people))
    plan = FaultPlan(spec.seed, tuple(sorted(faults)), {name: dict(params) for name, params in faults.items()})
    recording, stroke = spec.recording, stroke_span(spec.recording)
    if plan.has("person_leaves"):
        recording = injectors.person_leaving(recording, plan, stroke)
    if plan.has("person_approaches"):
        recording = injectors.person_approaching(recording, plan, stroke)
    spec = replace(spec, recording=recording, faults=plan)
    bystanders = draw_bystanders(spec, config, people)
    if plan.has("crossing_person"):
        others = _others(spec, people, "faults.crossing_person")
        other = others[(spec.index + len(bystanders)) % len(others)]
        bystanders += (injectors.crossing_bystander(plan, other, recording.duration, placement(spec, config)),)
    return replace(spec, bystanders=bystanders)


def recording_start(world: Any, spec: TrialSpec) -> float:
    """World time at which the participant's recording begins to play: 0, or after the walk-in and the turn."""
    return world.recording_start(0) if spec.walk_in else 0.0


class TrialScorer:
    """The scorer's view of one trial, from outside the loop: loop steps plus the world's ground truth."""

    def __init__(self, world: Any, fps: float, window: int):
        self.world = world
        self.lag = (window - 1) / fps
        self.windows: list[WindowScore] = []
        self.actions: list[tuple[float, Behavior]] = []
        self.first_done_t = math.nan
        self.first_completed = False
        self.interrupted = False
        self.dropped = 0
        self.min_distance = float(world.person_distance(0))

    def _is_participant(self, output: Any, track_id: int) -> bool:
        box = next((t.xyxy for t in output.tracks if t.track_id == track_id), None)
        return box is not None and self.world.person_for_box(box) == 0

    def on_step(self, step: LoopStep, t0: float) -> None:
        """Record what the loop did this frame (trial clock = world clock - t0)."""
        if step.frame is None:
            self.dropped += 1
        else:
            for prediction in step.output.predictions:
                if self._is_participant(step.output, prediction.track_id):
                    self.windows.append(WindowScore(prediction.t - self.lag - t0, prediction.t - t0,
                                                    np.asarray(prediction.fused), tuple(prediction.classes)))
        if step.command is not None:
            if self.actions and math.isnan(self.first_done_t):
                self.interrupted = True   # another command (e.g. a HALT) cut the first behaviour short
            self.actions.append((step.t - t0, step.command.behavior))

    def after_world_step(self, robot_state, now: float) -> None:
        """Ground truth after the world advanced: distance, and whether the first behaviour finished."""
        self.min_distance = min(self.min_distance, float(self.world.person_distance(0)))
        if self.actions and math.isnan(self.first_done_t) and not robot_state.busy and not robot_state.moving:
            self.first_done_t = now
            first = self.actions[0][1]
            # The robot reports HALT when its own safety (watchdog, lost person) cut the behaviour short.
            ran_to_end = robot_state.behavior is first
            self.first_completed = ran_to_end and not self.interrupted and (
                first not in APPROACHING_BEHAVIORS or self.min_distance >= SOCIAL_DISTANCE_M)


def trial_end(scorer: "TrialScorer", now: float, config: TrialConfig, *, stroke_end: float, duration: float,
              gesture_over: float) -> str | None:
    """None while the trial goes on; else why it ended ("" for a normal end, or the error)."""
    if now > config.max_duration_s:
        return f"trial hit the {config.max_duration_s:.0f} s limit"
    if not scorer.actions:
        return "" if now > max(stroke_end + config.decision_timeout_s, duration) else None
    # Recognition is observed to the end of the gesture, whether or not the robot has acted.
    finished = not math.isnan(scorer.first_done_t) and now - scorer.first_done_t >= config.settle_s
    timed_out = now - scorer.actions[0][0] > config.action_timeout_s
    return "" if (finished or timed_out) and now >= gesture_over else None


def run_trial(
    world: Any,
    loop: GreeterLoop,
    spec: TrialSpec,
    config: TrialConfig = TrialConfig(),
    *,
    observers: Sequence[TrialObserver] = (),
    sensing: str = "rendered",
    threshold: float = 0.7,
) -> TrialRecord:
    """Run one trial to its end and score it."""
    distance = placement(spec, config)
    world.reset([PersonSpec(recording=spec.recording, distance=distance, bearing=spec.bearing, facing=spec.facing,
                            walk_in=spec.walk_in), *spec.bystanders], seed=spec.seed)
    t0 = float(world.t)
    loop.reset(t0)
    fps = float(world.config.fps)
    window = int(getattr(getattr(getattr(loop.perception, "config", None), "windows", None), "window", 16))
    # The recording's times count from when it begins to play (after a walk-in), the trial's from t0.
    start = recording_start(world, spec)
    stroke = tuple(start + t for t in stroke_span(spec.recording))
    onset = start + gesture_onset(spec.recording)
    # Recognition is observed to the end of the gesture, whether or not the robot has acted:
    # the last window holding the gesture's final frame is classified one window later.
    gesture_over = start + gesture_end(spec.recording) + window / fps
    scorer = TrialScorer(world, fps, window)
    for obs in observers:
        obs.begin_trial(spec, world)
    while True:
        step = loop.step()
        scorer.on_step(step, t0)
        for obs in observers:
            obs.on_frame(world, step.frame, step.output, step.command)
        world.step()
        now = float(world.t) - t0
        scorer.after_world_step(world.robot.state(), now)
        error = trial_end(scorer, now, config, stroke_end=stroke[1], duration=start + spec.recording.duration,
                          gesture_over=gesture_over)
        if error is not None:
            break
    record = score_trial(
        trial=spec.index, participant=spec.participant, gesture=spec.gesture, take=spec.take,
        distance_m=distance, facing=spec.facing, stroke=stroke, onset=onset, windows=scorer.windows,
        actions=scorer.actions, first_action_completed=scorer.first_completed, min_distance_m=scorer.min_distance,
        contacts=int(world.contacts()), dropped_frames=scorer.dropped, duration_s=float(world.t) - t0,
        sensing=sensing, threshold=threshold, error=error,
        segments_mined=len(getattr(loop.miner, "records", ())) if loop.miner is not None else 0,
    )
    for obs in observers:
        obs.end_trial(record)
    return record


class _FaultStart:
    """Starts the fault hub on the trial's plan (none: a clean trial) at its first frame (a TrialObserver)."""

    def __init__(self, hub: Any, spec: TrialSpec):
        from scenarios.faults.plan import FaultPlan

        self.hub, self.plan = hub, spec.faults if spec.faults is not None else FaultPlan(spec.seed, ())

    def begin_trial(self, spec: TrialSpec, world: Any) -> None:
        self.hub.begin(self.plan, float(world.t))

    def on_frame(self, world: Any, frame: Frame | None, output: Any, command: Command | None) -> None:
        pass

    def end_trial(self, record: TrialRecord) -> None:
        pass


@dataclass
class ClosedLoop:
    """A world and the robot's loop (perception stack, policy, the world's G1) wired together; reused across trials."""

    world: Any
    loop: GreeterLoop
    recognizer: Any
    sensing: str = "rendered"
    miner_factory: Callable[[TrialSpec], Any] | None = None   # a fresh SegmentMiner per trial
    on_close: Callable[[], None] | None = None
    fault_hub: Any = None             # a scenarios.faults.injectors.FaultHub on the loop's edges; runs TrialSpec.faults

    @property
    def stack(self):
        """The perception stack of the loop."""
        return self.loop.perception

    @property
    def policy(self):
        """The policy of the loop."""
        return self.loop.policy

    def run(self, spec: TrialSpec, config: TrialConfig = TrialConfig(), observers: Sequence[TrialObserver] = ()) -> TrialRecord:
        """Run one trial in this loop."""
        self.loop.miner = self.miner_factory(spec) if self.miner_factory is not None else None
        threshold = float(getattr(getattr(self.loop.policy, "params", None), "threshold", 0.7))
        if self.fault_hub is not None:
            observers = [_FaultStart(self.fault_hub, spec), *observers]
        try:
            record = run_trial(self.world, self.loop, spec, config, observers=observers, sensing=self.sensing,
                               threshold=threshold)
            if self.loop.miner is not None:
                self.loop.miner.flush(float(self.world.t))
            return record
        finally:
            if self.loop.miner is not None:
                self.loop.miner.close()
                self.loop.miner = None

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
    robot_wrapper=None,
    backends: BackendConfig | None = None,
    world_config: WorldConfig | None = None,
    faults: bool = False,
) -> ClosedLoop:
    """Build the G1 world, the perception stack, the policy and the loop for ``recognizer``.

    ``backends`` names the implementation of each edge (default ``sim.backends.SIM_BACKENDS``: the
    world's camera, detector, pose sensor and G1, BoT-SORT, the conservative policy); any registered
    backend can stand in, e.g. ``detector="yolo11n-onnx"`` on the rendered frames. The wrappers (each
    ``component -> component``) let callers inject faults at one edge without touching the others.
    ``world_config`` is the world to build (its ``sensing`` is replaced by ``sensing``; default: the
    paper's). ``faults`` puts the fault campaign's injectors (``scenarios.faults.injectors``) on the
    camera, detector, tracker, pose estimator and the robot's odometry, driven by ``ClosedLoop.fault_hub``,
    which runs each ``TrialSpec.faults``.
    """
    import sg.hardware.backends  # noqa: F401  (so the robot's backends can be named too)
    from sg.perception.stack import PerceptionConfig, PerceptionStack
    from sim.backends import SIM_BACKENDS
    from sim.world import World

    world = World(replace(world_config or WorldConfig(), sensing=sensing), seed=world_seed)
    clock = lambda: float(world.t)  # noqa: E731
    chosen = replace(backends or SIM_BACKENDS, policy_params=policy_params)
    parts = build_parts(chosen, BuildContext(clock=clock, world=world))
    ident = lambda c: c  # noqa: E731
    detector = (detector_wrapper or ident)(parts.detector)
    tracker = (tracker_wrapper or ident)(parts.tracker)
    pose = (pose_wrapper or ident)(parts.pose)
    camera: Camera = (camera_wrapper or ident)(parts.camera)
    robot = (robot_wrapper or ident)(parts.robot)
    hub = None
    if faults:
        from scenarios.faults.injectors import DriftingLink, FaultHub, FaultyCamera, FaultyDetector, FaultyPose, FaultyTracker

        hub = FaultHub()
        camera = FaultyCamera(camera, hub, clock)
        detector, tracker, pose = FaultyDetector(detector, hub, camera), FaultyTracker(tracker, hub), FaultyPose(pose, hub, camera)
        robot.link = DriftingLink(robot.link, hub, clock)
    stack = PerceptionStack(detector, tracker, pose, recognizer, PerceptionConfig(camera=world.camera.intrinsics))
    loop = GreeterLoop(camera, stack, parts.policy, robot, clock=clock)
    return ClosedLoop(world=world, loop=loop, recognizer=recognizer, sensing=sensing,
                      miner_factory=miner_factory, on_close=on_close, fault_hub=hub)
