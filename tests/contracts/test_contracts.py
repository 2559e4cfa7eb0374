"""Every registered backend of every interface against its contract (``sg.runtime.contracts``).

The backends come from the registries themselves (after ``sg.hardware.backends`` and ``sim.backends``
have added theirs), so a new backend is checked as soon as it is registered. Simulated backends run in a
small world with one person; hardware backends run on constructed data: a written video, tiny
ONNX models with the real signatures, a dry-run link. Backends that need a device (a RealSense,
the robot's DDS network) must instead refuse clearly when it is absent.
"""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

import sg.hardware.backends  # noqa: F401  (adds the robot's backends to the registries)
import sim.backends  # noqa: F401  (adds the simulated backends to the registries)
from sg.core.types import Frame, Segment, Track, Window
from sg.runtime import contracts
from sg.runtime.backends import (CAMERAS, DETECTORS, POLICIES, POSE_ESTIMATORS, RECOGNIZERS, ROBOTS, TRACKERS,
                                 BackendConfig, BuildContext, create)

NEEDS_DEVICE = {("camera", "realsense"), ("robot", "g1-dds")}


@pytest.fixture(scope="module")
def world():
    from sim.motion.gestures import perform
    from sim.motion.participants import make_pool
    from sim.world import PersonSpec, World, WorldConfig

    w = World(WorldConfig(width=320, height=240), seed=0)
    take = perform(make_pool("lab", 1)[0], "wave", 0, lead_in_s=0.5, jitter_lead_in=False, tail_s=0.5)
    w.reset([PersonSpec(take, distance=2.3, bearing=0.05)])
    for _ in range(3):
        w.step()
    yield w
    w.close()


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    path = tmp_path_factory.mktemp("contracts") / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
    for i in range(8):
        bgr = np.zeros((480, 640, 3), np.uint8)
        bgr[..., 2] = 255
        bgr[10:20, 10 + i:20 + i] = 0
        writer.write(bgr)
    writer.release()
    return str(path)


@pytest.fixture(scope="module")
def config(video, yolo_path, rtmw_path, checkpoint):
    return BackendConfig(camera_source=video, det_model=str(yolo_path), pose_model=str(rtmw_path), checkpoint=checkpoint,
                         providers=("CPUExecutionProvider",), threads=1)


def _build(kind, name, config, world):
    if (kind, name) in NEEDS_DEVICE:
        pytest.skip("needs a device; see test_device_backends_refuse_clearly_without_their_device")
    ctx = BuildContext(clock=lambda: float(world.t), world=world) if name.startswith("sim-") else BuildContext()
    if name.endswith("-onnx") or name == "onnx":
        pytest.importorskip("onnxruntime")
    return create(kind, name, config, ctx)


def _frames(world, n=3):
    out = []
    for _ in range(n):
        world.step()
        out.append(world.camera.read())
    return out


def _red_frame():
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[..., 0] = 255
    return Frame(rgb, 0.0)


@pytest.mark.parametrize("name", sorted(CAMERAS))
def test_camera_contract(name, config, world):
    advance = world.step if name.startswith("sim-") else (lambda: None)
    contracts.check_camera(_build("camera", name, config, world), f"camera {name!r}", advance=advance)


@pytest.mark.parametrize("name", sorted(DETECTORS))
def test_detector_contract(name, config, world):
    detector = _build("detector", name, config, world)
    frames = _frames(world) if name.startswith("sim-") else [_red_frame()]
    found = contracts.check_detector(detector, frames, f"detector {name!r}")
    assert sum(len(d) for d in found) >= 1, f"detector {name!r} found nobody in a frame with a person"


@pytest.mark.parametrize("name", sorted(TRACKERS))
def test_tracker_contract(name, config, world):
    contracts.check_tracker(_build("tracker", name, config, world), f"tracker {name!r}")


@pytest.mark.parametrize("name", sorted(POSE_ESTIMATORS))
def test_pose_estimator_contract(name, config, world):
    pose = _build("pose", name, config, world)
    if name.startswith("sim-"):
        (frame,) = _frames(world, 1)
        det = world.detector.detect(frame)
        assert len(det) >= 1
        tracks = [Track(7, det.xyxy[0], float(det.score[0]))]
    else:
        frame, tracks = _red_frame(), [Track(3, np.float32([200, 40, 440, 460]), 0.9), Track(5, np.float32([10, 10, 120, 300]), 0.8)]
    poses = contracts.check_pose_estimator(pose, frame, tracks, f"pose {name!r}")
    assert any(p.keypoints[:, 2].max() > 0 for p in poses), f"pose {name!r} found no keypoint at all"


@pytest.mark.parametrize("name", sorted(RECOGNIZERS))
def test_recognizer_contract(name, config, world):
    recognizer = _build("recognizer", name, config, world)
    rng = np.random.default_rng(0)
    T = recognizer.window
    windows = [Window(tid, rng.uniform(0, 1, (T, len(recognizer.layout.body.indices), 3)).astype(np.float32) * [640, 480, 1],
                      rng.uniform(0, 1, (T, 42, 3)).astype(np.float32) * [640, 480, 1],
                      rng.uniform(0, 1, (T, 3)).astype(np.float32), float(T) / 30.0) for tid in (4, 2, 9)]
    contracts.check_recognizer(recognizer, windows, f"recognizer {name!r}")


@pytest.mark.parametrize("name", sorted(POLICIES))
def test_policy_contract(name, config, world):
    contracts.check_policy(_build("policy", name, config, world), f"policy {name!r}")


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_robot_contract(name, config, world):
    robot = _build("robot", name, config, world)
    if name.startswith("sim-"):
        world.reset([])

        def advance(t):
            while world.t < t - 1e-9:
                world.step()
    else:
        def advance(t):
            pass
    contracts.check_robot(robot, f"robot {name!r}", advance)


def test_labeler_contract_oracle():
    from sg.adaptation.labeling.oracle import GroundTruth, OracleConfig, OracleLabeler

    n = 41
    z = np.zeros
    segment = Segment("a", 2, 3.0, 7.0, z((n, 11, 3), np.float32), z((n, 42, 3), np.float32), z((n, 3), np.float32),
                      np.linspace(3.0, 7.0, n), "v", ("idle",), 0.5, (0.5, 0.1, 0.1), meta={"session": "s1"})
    labeler = OracleLabeler(GroundTruth({"s1": [(0.0, 4.0, "idle"), (4.0, 9.0, "wave")]}), OracleConfig(seed=1))
    contracts.check_labeler(labeler, segment, "labeler 'oracle'")


def test_labeler_contract_cloud(tmp_path, monkeypatch):
    """The cloud labeler on a stored segment, with the Gemini client replaced by a recorded answer."""
    import json
    import sys
    from types import SimpleNamespace

    from sg.adaptation.labeling.cloud import CloudVideoLabeler
    from sg.adaptation.segments.store import SegmentStore

    store = SegmentStore(tmp_path / "store")
    n = 11
    z = np.zeros
    segment = Segment("s1_a", 1, 100.0, 112.0, z((n, 11, 3), np.float32), z((n, 42, 3), np.float32), z((n, 3), np.float32),
                      np.linspace(100.0, 112.0, n), "v", ("idle",), 0.5, (0.5, 0.1, 0.1), meta={"session": "s1"})
    store.add(segment, [np.zeros((16, 16, 3), np.uint8)] * 13, [99.5 + i for i in range(13)], 1.0)
    answer = json.dumps({"clips": [{"start_s": 0.0, "end_s": 3.4, "label": "idle"},
                                   {"start_s": 3.4, "end_s": 20.0, "label": "thumbs up"}]})
    types = SimpleNamespace(GenerateContentConfig=lambda **kw: kw,
                            Part=SimpleNamespace(from_bytes=lambda data, mime_type: ("video", len(data))))
    monkeypatch.setitem(sys.modules, "google.genai", SimpleNamespace(types=types))
    monkeypatch.setitem(sys.modules, "google.genai.types", types)
    labeler = CloudVideoLabeler(store)
    labeler._client = SimpleNamespace(models=SimpleNamespace(generate_content=lambda **kw: SimpleNamespace(text=answer)))
    contracts.check_labeler(labeler, store.load("s1_a"), "labeler 'cloud'", span=(99.5, 112.5))   # the stored clip's 13 frames


def test_device_backends_refuse_clearly_without_their_device(config):
    for kind, name in sorted(NEEDS_DEVICE):
        with pytest.raises((ImportError, ConnectionError, OSError, RuntimeError, ValueError)) as err:
            create(kind, name, replace(config, interface="sg-no-such-nic"))
        message = str(err.value)
        assert any(word in message for word in ("pyrealsense2", "RealSense", "unitree_sdk2", "device", "interface")), message


def test_an_unknown_backend_names_the_field_and_the_choices(config):
    with pytest.raises(ValueError, match=r"BackendConfig.detector: unknown backend 'yolo9'; registered: .*sim-segmentation"):
        create("detector", "yolo9", config)


def test_a_broken_backend_is_caught():
    class Backwards:
        def detect(self, frame):
            from sg.core.types import Detections

            return Detections(np.float32([[50, 50, 10, 10]]), np.float32([0.9]))

    with pytest.raises(contracts.ContractError, match="x0 < x1"):
        contracts.check_detector(Backwards(), [_red_frame()], "detector 'backwards'")

    class Approacher:
        def reset(self):
            pass

        def decide(self, obs, now):
            from sg.core.types import Behavior, Command

            p = obs.target_person
            if p is not None and p.prediction is not None:
                return Command(Behavior.APPROACH, now, p.track_id, p.distance)
            return None

    with pytest.raises(contracts.ContractError, match="below the threshold"):
        contracts.check_policy(Approacher(), "policy 'approacher'")


def test_adding_a_detector_is_one_factory_and_one_registry_line(monkeypatch, config, world):
    class CentreBox:
        """A toy detector: one box in the middle of every frame."""

        def detect(self, frame):
            from sg.core.types import Detections

            w, h = frame.size
            return Detections(np.float32([[0.4 * w, 0.2 * h, 0.6 * w, 0.9 * h]]), np.float32([0.8]))

    monkeypatch.setitem(DETECTORS, "centre-box", lambda config, ctx: CentreBox())   # the one registry line
    detector = create("detector", "centre-box", config)
    contracts.check_detector(detector, [_red_frame()], "detector 'centre-box'")
    from sg.runtime.backends import build_parts

    parts = build_parts(replace(sim.backends.SIM_BACKENDS, detector="centre-box"),
                        BuildContext(clock=lambda: float(world.t), world=world))
    assert isinstance(parts.detector, CentreBox)
    assert math.isfinite(world.t)
