"""PerceptionStack on synthetic detections and poses, with a fake and with the real recognizer."""

import math

import numpy as np
import pytest
import torch

from sg.core.skeleton import HRI_LAYOUT
from sg.core.types import ALL_CLASSES, Detections, Frame, PersonPose, Prediction
from sg.perception.camera_model import PinholeCamera
from sg.perception.stack import FrameError, PerceptionConfig, PerceptionStack, estimate_distance
from sg.perception.tracking import BotSortTracker
from sg.perception.track_windows import WindowConfig

W, H = 640, 480
FPS = 30.0


class ScriptedDetector:
    """People as boxes; ``boxes(i)`` gives the frame's boxes."""

    def __init__(self, boxes):
        self.boxes, self.i = boxes, 0

    def detect(self, frame):
        b = np.asarray(self.boxes(self.i), np.float32).reshape(-1, 4)
        self.i += 1
        return Detections(b, np.full(len(b), 0.95, np.float32))


class BoxPose:
    """A pose filling each track's box; face frontal with confidence ``face_conf``."""

    def __init__(self, conf=0.9, face_conf=0.9, distance=2.0):
        self.conf, self.face_conf, self.distance = conf, face_conf, distance

    def estimate(self, frame, tracks):
        out = []
        for tr in tracks:
            x1, y1, x2, y2 = tr.xyxy
            kp = np.zeros((133, 3), np.float32)
            kp[:, 0] = np.linspace(x1, x2, 133)
            kp[:, 1] = np.linspace(y1, y2, 133)
            kp[:, 2] = self.conf
            out.append(PersonPose(tr.track_id, kp, np.float32([0.0, 0.0, self.face_conf]), tr.xyxy, self.distance))
        return out


class FakeRecognizer:
    """Always predicts ``label`` with probability ``p``; records every batch it is given."""

    classes = ALL_CLASSES
    layout = HRI_LAYOUT
    window = 16
    stride = 8

    def __init__(self, script=lambda i, w: ("wave", 0.9)):
        self.script, self.calls = script, []

    def predict(self, windows):
        self.calls.append(len(windows))
        out = []
        for w in windows:
            label, p = self.script(len(self.calls), w)
            probs = np.full(len(self.classes), (1 - p) / (len(self.classes) - 1), np.float32)
            probs[self.classes.index(label)] = p
            out.append(Prediction(w.track_id, self.classes, probs, probs, probs, 0.1, (0.1, 0.0, 0.1), w.t_end))
        return out


def _boxes(n):
    return lambda i: [[60 + 200 * k, 100, 160 + 200 * k, 420] for k in range(n)]


def _frame(i, depth=None):
    return Frame(np.zeros((H, W, 3), np.uint8), t=i / FPS, index=i, depth=depth)


def _stack(n=1, recognizer=None, pose=None, boxes=None, config=PerceptionConfig()):
    rec = recognizer or FakeRecognizer()
    stack = PerceptionStack(ScriptedDetector(boxes or _boxes(n)), BotSortTracker(), pose or BoxPose(), rec, config)
    return stack, rec


def test_one_person_gets_windows_predictions_face_and_target():
    stack, rec = _stack(1)
    outs = [stack.step(_frame(i)) for i in range(25)]
    classified = [i for i, o in enumerate(outs) if o.predictions]
    assert classified == [16, 24]
    last = outs[-1]
    (person,) = last.people
    assert person.prediction.label == "wave" and person.confident_label == "wave"
    assert person.face_present and person.distance == pytest.approx(2.0)
    assert last.target == person.track_id
    assert set(last.timings) >= {"detection", "tracking", "pose", "recognition", "total"}
    assert all(v >= 0 for v in last.timings.values())
    assert len(last.windows) == len(last.predictions) == 1


def test_three_aligned_people_are_classified_in_one_batched_call():
    stack, rec = _stack(3, config=PerceptionConfig(windows=WindowConfig(schedule="aligned")))
    for i in range(41):
        stack.step(_frame(i))
    assert rec.calls == [3, 3, 3, 3]  # frames 16, 24, 32, 40


def test_three_staggered_people_cost_one_window_per_frame_and_each_is_classified_every_stride():
    stack, rec = _stack(3)
    frames_of: dict[int, list[int]] = {}
    for i in range(60):
        for pred in stack.step(_frame(i)).predictions:
            frames_of.setdefault(pred.track_id, []).append(i)
    assert set(rec.calls) == {1}
    assert len(frames_of) == 3 and all(set(np.diff(f)) == {8} for f in frames_of.values())
    assert len({f[0] % 8 for f in frames_of.values()}) == 3   # three different phases


def test_the_stack_follows_the_recognizers_window_and_stride():
    rec = FakeRecognizer()
    rec.window, rec.stride = 8, 4
    stack, _ = _stack(1, recognizer=rec)
    classified = [i for i in range(20) if stack.step(_frame(i)).predictions]
    assert classified == [8, 12, 16]


def test_the_confident_label_survives_unconfident_windows():
    script = lambda call, w: ("stop", 0.95) if call == 1 else ("come", 0.4)
    stack, _ = _stack(1, recognizer=FakeRecognizer(script))
    for i in range(33):
        out = stack.step(_frame(i))
    (person,) = out.people
    assert person.prediction.label == "come" and person.prediction.confidence == pytest.approx(0.4)
    assert person.confident_label == "stop"


def test_a_person_who_leaves_is_kept_briefly_then_dropped():
    boxes = lambda i: [[100, 100, 200, 420]] if i < 20 else []
    stack, _ = _stack(boxes=boxes)
    people = [len(stack.step(_frame(i)).people) for i in range(20 + 30 + 60)]
    assert people[19] == 1
    assert people[20 + 10] == 1            # within keep_lost_s (0.5 s)
    assert people[20 + 20] == 0            # gone from view
    assert stack._people == {}             # and, after forget_s, forgotten


def test_all_zero_confidence_keypoints_give_no_predictions():
    stack, rec = _stack(1, pose=BoxPose(conf=0.0, face_conf=0.0))
    outs = [stack.step(_frame(i)) for i in range(40)]
    assert rec.calls == [] and all(o.predictions == () for o in outs)
    assert not outs[-1].people[0].face_present


def test_a_detector_that_sees_nobody_is_fine():
    stack, rec = _stack(boxes=lambda i: [])
    out = stack.step(_frame(0))
    assert out.people == () and out.target is None and out.tracks == ()


def test_reset_forgets_everything():
    stack, _ = _stack(2)
    for i in range(20):
        stack.step(_frame(i))
    stack.reset()
    assert stack.target is None and stack._people == {}


@pytest.mark.parametrize("bad, field", [
    (Frame(np.zeros((H, W), np.uint8), 0.0), "Frame.rgb"),
    (Frame(np.zeros((H, W, 3), np.float32), 0.0), "Frame.rgb"),
    (Frame(np.zeros((H, W, 3), np.uint8), float("nan")), "Frame.t"),
    (Frame(np.zeros((H, W, 3), np.uint8), 0.0, depth=np.zeros((10, 10), np.float32)), "Frame.depth"),
])
def test_bad_frames_raise_frame_error_naming_the_field(bad, field):
    stack, _ = _stack(1)
    with pytest.raises(FrameError, match=field):
        stack.step(bad)


def test_distance_from_pose_then_depth_then_box_height():
    frame = _frame(0, depth=np.full((H, W), 3.2, np.float32))
    pose = PersonPose(0, np.zeros((133, 3), np.float32), np.zeros(3, np.float32), np.float32([100, 100, 200, 400]))
    camera = PinholeCamera.from_hfov(W, H, math.radians(69.4))
    assert estimate_distance(pose, frame, camera, 1.7) == pytest.approx(3.2)
    no_depth = _frame(0)
    focal = 320 / math.tan(math.radians(69.4) / 2)
    assert estimate_distance(pose, no_depth, camera, 1.7) == pytest.approx(focal * 1.7 / 300)
    cropped = PersonPose(0, pose.keypoints, pose.face, np.float32([100, 0, 200, 400]))
    assert math.isnan(estimate_distance(cropped, no_depth, camera, 1.7))
    known = PersonPose(0, pose.keypoints, pose.face, pose.xyxy, distance=1.4)
    assert estimate_distance(known, frame, camera, 1.7) == 1.4


def test_the_real_recognizer_plugs_in_unchanged():
    from sg.recognition.model import DualStreamGCN, ModelConfig
    from sg.recognition.recognizer import Recognizer

    torch.manual_seed(0)
    torch.set_num_threads(1)
    recognizer = Recognizer(DualStreamGCN(ModelConfig.small(), len(ALL_CLASSES)), ALL_CLASSES)
    stack = PerceptionStack(ScriptedDetector(_boxes(2)), BotSortTracker(), BoxPose(), recognizer)
    outs = [stack.step(_frame(i)) for i in range(25)]
    preds = [p for out in outs for p in out.predictions]
    assert {p.track_id for p in preds} == {t.track_id for t in outs[-1].tracks} and len(outs[-1].tracks) == 2
    assert all(p.fused.shape == (len(ALL_CLASSES),) and abs(float(p.fused.sum()) - 1) < 1e-4 for p in preds)
    assert all(0.0 <= p.u <= 1.0 for p in preds)


def test_a_clock_that_restarts_starts_the_stack_afresh_with_a_warning():
    stack, rec = _stack(1)
    for i in range(40):
        stack.step(_frame(i))
    with pytest.warns(RuntimeWarning, match="new clock"):
        out = stack.step(_frame(0))
    assert out.tracks and out.tracks[0].track_id == 0  # ids restart too
    classified = [i for i in range(1, 20) if stack.step(_frame(i)).predictions]
    assert classified == [16]


def test_a_slightly_out_of_order_frame_is_tolerated():
    stack, _ = _stack(1)
    for i in range(20):
        stack.step(_frame(i))
    out = stack.step(_frame(18))  # a late frame: no reset, the tracker keeps its answer
    assert out.people and out.people[0].track_id == 0


def test_among_three_people_the_one_who_beckons_becomes_the_target_and_stays():
    """The person at the right edge beckons from t = 1 s; the others (one of them central) idle unconfidently."""
    def script(call, w):
        x = float(np.mean(w.body[-1, :, 0]))
        return ("come", 0.92) if 450 < x < 570 and w.t_end > 1.0 else ("idle", 0.5)

    stack, _ = _stack(3, recognizer=FakeRecognizer(script))
    targets = [stack.step(_frame(i)).target for i in range(90)]
    beckoner = next(t.track_id for t in stack.step(_frame(90)).tracks if 450 < (t.xyxy[0] + t.xyxy[2]) / 2 < 570)
    assert targets[0] is not None
    switch = targets.index(beckoner)
    assert 30 <= switch <= 45                     # after the first confident "come" window (+ switch_frames)
    assert set(targets[switch:]) == {beckoner}    # and it does not flicker afterwards
