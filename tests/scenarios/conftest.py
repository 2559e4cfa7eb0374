"""Test doubles for the closed loop: a scripted recognizer and a small kinematic world.

The scripted recognizer makes the controller act on demand (the adversarial case for safety
tests); the kinematic world (the real G1 backend, no MuJoCo) lets the trial's termination and
scoring be tested in milliseconds. Real-world tests use ``sim.world.World``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import pytest

from sg.core.skeleton import HRI_LAYOUT
from sg.core.types import ALL_CLASSES, Command, Detections, Frame, PersonPose, Prediction
from sg.hardware.g1 import G1Robot, G1RobotConfig
from sg.hardware.g1_link import DryRunLink


class ScriptedRecognizer:
    """Recognizer stand-in: ``script(t_end, track_id) -> (label, p)`` decides every prediction."""

    def __init__(self, script: Callable[[float, int], tuple[str, float]], classes=ALL_CLASSES):
        self.classes = tuple(classes)
        self.layout = HRI_LAYOUT
        self.window = 16
        self.stride = 8
        self.version = "scripted"
        self.script = script
        self.calls = 0

    def predict(self, windows):
        self.calls += 1
        out = []
        for w in windows:
            label, p = self.script(float(w.t_end), int(w.track_id))
            probs = np.full(len(self.classes), (1.0 - p) / (len(self.classes) - 1), np.float32)
            probs[self.classes.index(label)] = p
            out.append(Prediction(w.track_id, self.classes, probs, probs.copy(), probs.copy(), 0.1, (0.1, 0.0, 0.1),
                                  float(w.t_end)))
        return out


@pytest.fixture
def scripted():
    """Factory of scripted recognizers."""
    return ScriptedRecognizer


# --- a kinematic world with the contract-C surface -------------------------------------------------------


@dataclass
class _Config:
    fps: float = 30.0


class LoggedG1Robot(G1Robot):
    """The real G1 backend over a dry-run link, keeping the commands it executed."""

    def __init__(self, clock):
        super().__init__(DryRunLink(), G1RobotConfig(), clock)
        self.executed: list[Command] = []

    def execute(self, command: Command) -> None:
        self.executed.append(command)
        super().execute(command)

    def reset(self, now: float = 0.0) -> None:
        super().reset(now)
        self.executed = []


class KinematicWorld:
    """One person standing at ``distance`` straight ahead of the real G1 backend, which dead-reckons its base.

    Boxes and keypoints come from a fixed layout; the perceived distance follows the robot's own
    odometry, as a depth camera's would.
    """

    def __init__(self, drop_every: int = 0):
        self.config = _Config()
        self.t = 0.0
        self.people = []
        self.person_x = 2.0
        self.robot = LoggedG1Robot(lambda: self.t)
        self.camera = self
        self.detector = self
        self.pose_estimator = self
        self._index = 0
        self.drop_every = drop_every
        self.closed = False

    def reset(self, people, seed=None):
        self.people = list(people)
        self.person_x = float(people[0].distance)
        self.t = 0.0
        self._index = 0
        self.robot.reset(0.0)

    def step(self):
        self.t = round(self.t + 1.0 / self.config.fps, 9)

    def person_distance(self, i):
        return self.person_x - self.robot.state().base_xy[0]

    def person_for_box(self, xyxy):
        return 0

    def min_person_distance(self):
        return self.person_distance(0)

    def contacts(self):
        return 0

    def keypoints_3d(self, i):
        return np.zeros((133, 3), np.float32)

    def close(self):
        self.closed = True

    # camera / detector / pose estimator
    def read(self):
        self._index += 1
        if self.drop_every and self._index % self.drop_every == 0:
            raise TimeoutError("no frame")
        return Frame(np.zeros((480, 640, 3), np.uint8), self.t, self._index)

    def _box(self):
        h = 300.0 / self.person_distance(0)
        return np.array([300 - h / 4, 240 - h / 2, 340 + h / 4, 240 + h / 2], np.float32)

    def detect(self, frame):
        return Detections(self._box()[None], np.array([0.9], np.float32))

    def estimate(self, frame, tracks):
        rng = np.random.default_rng(frame.index)
        out = []
        for tr in tracks:
            kp = np.zeros((133, 3), np.float32)
            kp[:, 0] = 320 + rng.normal(0, 1, 133)
            kp[:, 1] = 240 + rng.normal(0, 1, 133)
            kp[:, 2] = 0.9
            out.append(PersonPose(tr.track_id, kp, np.array([0.0, 0.0, 0.95], np.float32), tr.xyxy,
                                  distance=self.person_distance(0)))
        return out


@pytest.fixture
def kinematic_world():
    """Factory of kinematic worlds."""
    return KinematicWorld


@pytest.fixture(scope="session")
def pools(tmp_path_factory):
    """Synthetic perception traces of a "lab" and an "adapt" pool (plumbing for tune and its plots, not a measurement)."""
    from scenarios.env.traces import synthetic_traces

    root = tmp_path_factory.mktemp("pools")
    paths = {}
    for pool, seed in (("lab", 1), ("adapt", 2)):
        paths[pool] = root / f"{pool}.npz"
        synthetic_traces(ALL_CLASSES, participants=1, seed=seed, pool=pool).save(paths[pool])
    return paths

