"""Full mode: the MuJoCo world, the rendered perception stack and the world's G1, one frame per tick.

The trials are those of ``scenarios.greeter`` for the same pool, takes and seed (participants x
gestures x takes of ``live_pool_specs``, placed by ``scenarios.trial.placement``), or one per file of
a folder of recordings as ``scenarios.greeter --recordings`` plays them, and the
world, stack and robot are wired by ``scenarios.trial.make_closed_loop``, so a full-mode episode
is the protocol's trial with the environment's policy in the loop.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from scenarios.env.session import TrialInfo
from sg.core.types import ALL_CLASSES

from sg.core.assets import DEFAULT_CHECKPOINT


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
    recordings: str | None = None             # a folder of sg-recording/1 files instead of the pool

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
    """A session Backend over the MuJoCo world: its head camera, the perception stack, the world's G1."""

    images = True

    def __init__(self, config: FullModeConfig = FullModeConfig(), recognizer=None):
        from scenarios.greeter import GreeterConfig, live_pool_specs, recording_specs
        from scenarios.trial import TrialConfig, make_closed_loop
        from sg.runtime.backends import load_recognizer
        from sim.motion.participants import make_pool

        self.config = config
        if config.recordings is not None:
            self._specs = recording_specs(GreeterConfig(gestures=tuple(config.gestures), seed=config.seed,
                                                        sensing=config.sensing, recordings=config.recordings))
        else:
            participants = config.participants or len(make_pool(config.pool))
            self._specs = live_pool_specs(GreeterConfig(
                participants=participants, trials=config.takes, gestures=tuple(config.gestures),
                seed=config.seed, pool=config.pool, sensing=config.sensing))
        self._trial_config = TrialConfig()
        self.recognizer = recognizer if recognizer is not None else load_recognizer(config.checkpoint)
        self._closed_loop = make_closed_loop(self.recognizer, sensing=config.sensing, world_seed=config.seed)
        self.world = self._closed_loop.world
        self.camera = self._closed_loop.loop.camera
        self.perception = self._closed_loop.stack
        self.robot = self._closed_loop.loop.robot
        self.classes = tuple(self.recognizer.classes)
        self.fps = float(self.world.config.fps)
        self.window = int(self.recognizer.window)
        self.stride = int(self.recognizer.stride)
        self.num_trials = len(self._specs)
        self.sensing = config.sensing
        self.image_size = (self.world.config.width, self.world.config.height)
        self._closed = False

    @property
    def t(self) -> float:
        """The trial clock: the world's (0 at each trial's start)."""
        return float(self.world.t)

    def spec(self, index: int):
        """The scenarios.trial TrialSpec of trial ``index``."""
        return self._specs[index]

    def set_face_hysteresis(self, on: float, off: float) -> None:
        """Rebuild the stack with other face-presence thresholds (from the next trial on)."""
        from sg.perception.stack import PerceptionStack

        s = self.perception
        face = replace(s.config.face, on_threshold=float(on), off_threshold=float(off))
        self.perception = PerceptionStack(s.detector, s.tracker, s.pose_estimator, s.recognizer,
                                          replace(s.config, face=face))

    def begin(self, index: int, rng: np.random.Generator) -> TrialInfo:
        """Place trial ``index``'s participant as scenarios.trial does (``rng`` unused: trials are seeded)."""
        del rng  # Each trial carries its own seed, as in scenarios.greeter.
        from scenarios.trial import gesture_end, gesture_onset, placement, stroke_span
        from sim.world import PersonSpec

        if not 0 <= index < self.num_trials:
            raise IndexError(f"trial {index} out of range: the pool has {self.num_trials} trials")
        spec = self._specs[index]
        distance = placement(spec, self._trial_config)
        self.world.reset([PersonSpec(recording=spec.recording, distance=distance, bearing=spec.bearing,
                                     facing=spec.facing)], seed=spec.seed)
        rec = spec.recording
        return TrialInfo(index=index, gesture=spec.gesture, participant=spec.participant, take=spec.take,
                         facing=spec.facing, distance0=distance, stroke=stroke_span(rec), onset=gesture_onset(rec),
                         end=gesture_end(rec), duration=float(rec.duration))

    def advance(self) -> None:
        """One camera frame of the world."""
        self.world.step()

    def person_distance(self, i: int) -> float:
        """Scorer only: the robot's pelvis to person ``i``, metres."""
        return float(self.world.person_distance(i))

    def person_for_box(self, xyxy: np.ndarray) -> int | None:
        """Scorer only: the person an image box covers now."""
        return self.world.person_for_box(xyxy)

    def contacts(self) -> int:
        """Robot-avatar contacts so far in this trial."""
        return int(self.world.contacts())

    def close(self) -> None:
        """Release the world's renderer; idempotent."""
        if not self._closed:
            self._closed = True
            self._closed_loop.close()
