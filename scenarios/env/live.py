"""Full mode: the MuJoCo world, the rendered perception stack and SimRobot, one frame per tick.

The trials are those of ``scenarios.greeter`` for the same pool, takes and seed (participants x
gestures x takes of ``live_pool_specs``, placed by ``scenarios.trial.placement``), and the
world and stack are wired by ``scenarios.trial.make_closed_loop``, so a full-mode episode is
the protocol's trial with the environment's agent in the controller's place.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from scenarios.env.session import TrialInfo
from sg.control import PersonState
from sg.types import ALL_CLASSES, Command, Prediction, RobotState

DEFAULT_CHECKPOINT = "assets/models/default.safetensors"


@dataclass(frozen=True)
class FullModeConfig:
    """Which trials the world plays and how it senses them."""

    pool: str = "lab"                         # participant pool of sim.motion.participants
    participants: int | None = None           # the first n of the pool; None = all
    gestures: tuple[str, ...] = ALL_CLASSES
    takes: int = 1                            # takes per gesture per participant
    seed: int = 0                             # trial seeds, as scenarios.greeter --seed
    sensing: str = "rendered"                 # or "ground-truth"
    checkpoint: str = DEFAULT_CHECKPOINT

    def __post_init__(self):
        unknown = [g for g in self.gestures if g not in ALL_CLASSES]
        if unknown or not self.gestures:
            raise ValueError(f"FullModeConfig.gestures: unknown {unknown or 'empty list'}; known: {ALL_CLASSES}")
        if self.takes < 1:
            raise ValueError(f"FullModeConfig.takes must be >= 1, got {self.takes}")
        if self.participants is not None and self.participants < 1:
            raise ValueError(f"FullModeConfig.participants must be >= 1 or None, got {self.participants}")
        if self.sensing not in ("rendered", "ground-truth"):
            raise ValueError(f"FullModeConfig.sensing must be 'rendered' or 'ground-truth', got {self.sensing!r}")


class LiveWorld:
    """A session Backend over the MuJoCo world and the perception stack."""

    def __init__(self, config: FullModeConfig = FullModeConfig(), recognizer=None):
        from scenarios.greeter import GreeterConfig, live_pool_specs
        from scenarios.trial import TrialConfig, load_recognizer, make_closed_loop
        from sim.motion.participants import make_pool

        self.config = config
        participants = config.participants or len(make_pool(config.pool))
        self._specs = live_pool_specs(GreeterConfig(
            participants=participants, trials=config.takes, gestures=tuple(config.gestures),
            seed=config.seed, pool=config.pool, sensing=config.sensing))
        self._trial_config = TrialConfig()
        self.recognizer = recognizer if recognizer is not None else load_recognizer(config.checkpoint)
        self.loop = make_closed_loop(self.recognizer, sensing=config.sensing, world_seed=config.seed)
        self.world, self.stack = self.loop.world, self.loop.stack
        self.classes = tuple(self.recognizer.classes)
        self.fps = float(self.world.config.fps)
        self.window = int(self.recognizer.window)
        self.num_trials = len(self._specs)
        self.sensing = config.sensing
        self.image_size = (self.world.config.width, self.world.config.height)
        self._frame = None
        self._output = None
        self._spec = None
        self._closed = False

    def spec(self, index: int):
        """The scenarios.trial TrialSpec of trial ``index``."""
        return self._specs[index]

    def set_face_hysteresis(self, on: float, off: float) -> None:
        """Rebuild the stack with other face-presence thresholds (from the next trial on)."""
        from sg.perception.stack import PerceptionStack

        s = self.stack
        face = replace(s.config.face, on_threshold=float(on), off_threshold=float(off))
        self.stack = PerceptionStack(s.detector, s.tracker, s.pose_estimator, s.recognizer,
                                     replace(s.config, face=face))

    def begin(self, index: int, rng: np.random.Generator) -> TrialInfo:
        """Place trial ``index``'s participant as scenarios.greeter does (``rng`` unused: trials are seeded)."""
        del rng  # Each trial carries its own seed, as in scenarios.greeter.
        from scenarios.trial import placement, stroke_span
        from sim.world import PersonSpec

        if not 0 <= index < self.num_trials:
            raise IndexError(f"trial {index} out of range: the pool has {self.num_trials} trials")
        spec = self._spec = self._specs[index]
        distance = placement(spec, self._trial_config)
        self.world.reset([PersonSpec(recording=spec.recording, distance=distance, bearing=spec.bearing,
                                     facing=spec.facing)], seed=spec.seed)
        self.stack.reset()
        self._sense()
        stroke = stroke_span(spec.recording)
        return TrialInfo(index=index, gesture=spec.gesture, participant=spec.participant, take=spec.take,
                         facing=spec.facing, distance0=distance, stroke=stroke,
                         duration=float(spec.recording.duration))

    def _sense(self) -> None:
        self._frame = self.world.camera.read()
        self._output = self.stack.step(self._frame)

    def perceive(self) -> tuple[tuple[PersonState, ...], int | None, list[Prediction]]:
        """The stack's people, target and this frame's predictions."""
        out = self._output
        return tuple(out.people), out.target, list(out.predictions)

    def output(self):
        """The stack's PerceptionOutput of the current frame."""
        return self._output

    def execute(self, command: Command) -> None:
        """Send a command to SimRobot."""
        self.world.robot.execute(command)

    def robot_state(self) -> RobotState:
        """SimRobot's state."""
        return self.world.robot.state()

    def advance(self) -> None:
        """One camera frame of the world, then perception of the new frame."""
        self.world.step()
        self._sense()

    def true_distance(self) -> float:
        """Robot base to the participant, metres."""
        return float(self.world.person_distance(0))

    def contacts(self) -> int:
        """Robot-avatar contacts so far in this trial."""
        return int(self.world.contacts())

    def camera_image(self) -> np.ndarray | None:
        """The head camera's current image (a copy)."""
        return None if self._frame is None else self._frame.rgb.copy()

    def close(self) -> None:
        """Release the world's renderer; idempotent."""
        if not self._closed:
            self._closed = True
            self.loop.close()
