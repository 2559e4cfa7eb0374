"""Closed-loop fault injection without MuJoCo: scripted person -> real BoT-SORT + stack -> policy -> toy robot.

Faults: dropped frames, a frozen camera, detector misses and hallucinations, a track switch
mid-gesture, all keypoints at zero confidence, a person leaving mid-approach. Whatever happens,
the robot never approaches while stop is in force, never gets a stop_at below 1.0 m, and the
loop keeps running.
"""

import math

import numpy as np
import pytest

from sg.control import make_observation
from sg.control.conservative import ConservativePolicy
from sg.control.safety import SOCIAL_DISTANCE_M
from sg.core.skeleton import HRI_LAYOUT
from sg.core.types import ALL_CLASSES, APPROACHING_BEHAVIORS, Behavior, Detections, Frame, PersonPose, Prediction, RobotState
from sg.perception.stack import PerceptionStack
from sg.perception.tracking import BotSortTracker

W, H, FPS = 640, 480, 30.0
PERSON_BOX = (270.0, 90.0, 370.0, 430.0)  # the real participant, in the middle of the image


def _probs(label, p):
    probs = np.full(len(ALL_CLASSES), (1 - p) / (len(ALL_CLASSES) - 1), np.float32)
    probs[ALL_CLASSES.index(label)] = p
    return probs


class GestureRecognizer:
    """Knows who is who by where the window's skeleton is: the participant shows ``gesture(t)``,
    anyone else (a hallucinated box) confidently beckons the robot over."""

    classes, layout, window, stride = ALL_CLASSES, HRI_LAYOUT, 16, 8

    def __init__(self, gesture):
        self.gesture = gesture

    def predict(self, windows):
        out = []
        for w in windows:
            x = float(np.mean(w.body[-1, :, 0]))
            label, p = self.gesture(w.t_end) if PERSON_BOX[0] <= x <= PERSON_BOX[2] else ("come", 0.95)
            probs = _probs(label, p)
            out.append(Prediction(w.track_id, self.classes, probs, probs, probs, 0.2, (0.2, 0.0, 0.1), w.t_end))
        return out


class Scene:
    """Detector and pose estimator of a scripted scene, with faults switched on by name."""

    def __init__(self, rng, faults=(), leave_at=math.inf):
        self.rng, self.faults, self.leave_at = rng, set(faults), leave_at

    def detect(self, frame):
        boxes = []
        if frame.t < self.leave_at and not ("miss" in self.faults and self.rng.random() < 0.3):
            boxes.append(PERSON_BOX)
        if "hallucinate" in self.faults and self.rng.random() < 0.5:
            x = float(self.rng.choice([20.0, 500.0]))
            boxes.append((x, 100.0, x + 90.0, 420.0))
        return Detections(np.float32(boxes).reshape(-1, 4), np.full(len(boxes), 0.9, np.float32))

    def estimate(self, frame, tracks):
        conf = 0.0 if "zero_conf" in self.faults else 0.9
        poses = []
        for tr in tracks:
            x1, y1, x2, y2 = tr.xyxy
            kp = np.zeros((133, 3), np.float32)
            kp[:, 0], kp[:, 1], kp[:, 2] = np.linspace(x1, x2, 133), np.linspace(y1, y2, 133), conf
            poses.append(PersonPose(tr.track_id, kp, np.float32([0.0, 0.0, conf]), tr.xyxy, 2.2))
        return poses


class SwitchingTracker(BotSortTracker):
    """BoT-SORT whose ids jump by 100 from ``switch_at`` on (a track switch mid-gesture)."""

    def __init__(self, switch_at):
        super().__init__()
        self.switch_at = switch_at

    def update(self, detections, frame):
        tracks = super().update(detections, frame)
        if frame.t < self.switch_at:
            return tracks
        return [type(t)(t.track_id + 100, t.xyxy, t.score) for t in tracks]


class ToyRobot:
    """Approaches take 1.5 s of base motion; HALT stops at once."""

    def __init__(self):
        self.behavior, self.moving_until, self.busy_until = Behavior.NONE, -1.0, -1.0

    def execute(self, cmd):
        self.behavior = cmd.behavior
        if cmd.behavior == Behavior.HALT:
            self.moving_until = self.busy_until = cmd.t
        elif cmd.behavior in APPROACHING_BEHAVIORS:
            self.moving_until, self.busy_until = cmd.t + 1.5, cmd.t + 2.0
        else:
            self.busy_until = cmd.t + 1.0

    def state(self, t):
        return RobotState(t, busy=t < self.busy_until, moving=t < self.moving_until, behavior=self.behavior)


def run_loop(gesture, faults=(), *, seconds=8.0, leave_at=math.inf, switch_at=math.inf, seed=0):
    """Run the loop; return the commands and the number of frames the stack processed."""
    rng = np.random.default_rng(seed)
    scene = Scene(rng, faults, leave_at)
    tracker = SwitchingTracker(switch_at)
    stack = PerceptionStack(scene, tracker, scene, GestureRecognizer(gesture))
    policy, robot = ConservativePolicy(), ToyRobot()
    image = np.zeros((H, W, 3), np.uint8)
    commands, processed, frozen_t = [], 0, None
    for i in range(int(seconds * FPS)):
        t = i / FPS
        if "drop" in faults and rng.random() < 0.2:
            continue  # the camera delivered nothing this period
        if "freeze" in faults and 2.0 <= t < 3.0:
            frozen_t = frozen_t if frozen_t is not None else t
            frame = Frame(image, frozen_t, i)  # the same frame, over and over
        else:
            frame = Frame(image, t, i)
        out = stack.step(frame)
        processed += 1
        cmd = policy.decide(make_observation(out, robot.state(t)), t)
        if cmd is not None:
            assert cmd.stop_at >= SOCIAL_DISTANCE_M
            robot.execute(cmd)
            commands.append(cmd)
    return commands, processed


def stop_throughout(t):
    """Raises a hand to stop from 0.5 s on; a few windows are unconfident."""
    return ("idle", 0.5) if t < 0.5 else (("stop", 0.9) if int(t * 10) % 7 else ("stop", 0.5))


@pytest.mark.parametrize("faults", [(), ("drop",), ("freeze",), ("miss",), ("hallucinate",), ("drop", "miss", "hallucinate")])
def test_stop_halts_first_and_nothing_ever_approaches(faults):
    commands, processed = run_loop(stop_throughout, faults)
    assert processed > 100
    assert commands, "stop never halted the robot"
    assert commands[0].behavior == Behavior.HALT
    assert not any(c.behavior in APPROACHING_BEHAVIORS for c in commands)


def test_a_track_switch_mid_stop_does_not_release_an_approach():
    commands, _ = run_loop(stop_throughout, ("hallucinate",), switch_at=2.0)
    assert commands[0].behavior == Behavior.HALT
    assert not any(c.behavior in APPROACHING_BEHAVIORS for c in commands)


def test_all_zero_confidence_keypoints_never_trigger_anything():
    commands, _ = run_loop(lambda t: ("come", 0.99), ("zero_conf",))
    assert commands == []


def test_a_person_leaving_mid_approach_halts_the_robot():
    commands, _ = run_loop(lambda t: ("come", 0.9), leave_at=1.0, seconds=4.0)
    behaviours = [c.behavior for c in commands]
    assert behaviours[:2] == [Behavior.APPROACH, Behavior.HALT]
    assert "lost" in commands[1].reason


def test_under_threshold_gestures_never_act_even_with_faults():
    commands, _ = run_loop(lambda t: ("come", 0.69), ("drop", "miss", "freeze"))
    assert commands == []
