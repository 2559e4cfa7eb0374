"""The rerun recording and the video of a trial, read back."""

import cv2
import numpy as np

from scenarios.trial import TrialConfig, TrialSpec, run_trial
from scenarios.visualize import SKELETON_EDGES, RerunTrialLogger, VideoTrialWriter, draw_overlays, merge_rrd
from sg.control.conservative import ConservativePolicy
from sg.core.types import ALL_CLASSES
from sg.perception.stack import PerceptionStack
from sg.perception.tracking import BotSortTracker
from sg.runtime.loop import GreeterLoop
from sim.motion.recording import Recording


def _trial(world, recognizer, observers, index):
    rec = Recording(joints=np.zeros((45, 133, 3), np.float32), fps=30.0, label="wave", participant="live-0",
                    phases=np.array([[0.3, 1.2]], np.float32))
    stack = PerceptionStack(world.detector, BotSortTracker(), world.pose_estimator, recognizer)
    loop = GreeterLoop(world.camera, stack, ConservativePolicy(), world.robot, clock=lambda: world.t)
    spec = TrialSpec(index=index, participant="live-0", gesture="wave", take=0, recording=rec, seed=index, distance_m=2.2)
    return run_trial(world, loop, spec, TrialConfig(decision_timeout_s=0.3), observers=observers)


def _column(reader, entity, column):
    values = []
    for chunk in reader.stream().filter(content=entity, is_static=False).to_chunks():
        batch = chunk.to_record_batch()
        values += batch.column(column).to_pylist()
    return values


def test_rerun_recording_reads_back(tmp_path, kinematic_world, scripted):
    from rerun.chunk import RrdReader

    recognizer = scripted(lambda t, tid: ("wave", 0.9))
    records = []
    for i in range(2):
        world = kinematic_world()
        records.append(_trial(world, recognizer, [RerunTrialLogger(tmp_path / f"trial-{i:04d}.rrd", ALL_CLASSES)], i))
    out = tmp_path / "run.rrd"
    merge_rrd(sorted(tmp_path.glob("trial-*.rrd")), out)
    reader = RrdReader(str(out))
    assert [r.application_id for r in reader.recordings()] == ["sociogesture_greeter"]
    frames = sum(round(r.duration_s * 30) for r in records)
    assert len(_column(reader, "/robot/head_cam/rgb", "EncodedImage:blob")) == frames
    assert len(_column(reader, "/robot/head_cam/rgb/boxes", "Boxes2D:labels")) == frames
    points = _column(reader, "/robot/head_cam/rgb/pose/track_0", "Points2D:keypoint_ids")
    assert points and max(len(p) for p in points) > 50   # body + both hands drawn
    waves = _column(reader, "/predictions/track_0/wave", "Scalars:scalars")
    assert waves and all(abs(v[0] - 0.9) < 1e-6 for v in waves)
    assert len(_column(reader, "/predictions/track_0/u", "Scalars:scalars")) == len(waves)
    texts = [t for ts in _column(reader, "/events/behavior", "TextLog:text") for t in (ts if isinstance(ts, list) else [ts])]
    assert any(t.startswith("wave_back -> track 0") for t in texts)
    assert sum("done: recognized wave" in t for t in texts) == 2
    assert len(_column(reader, "/world/robot", "Transform3D:translation")) == frames
    assert len(_column(reader, "/world/person_0/joints", "Points3D:positions")) == frames
    trials = _column(reader, "/robot/head_cam/rgb", "trial")
    assert sorted(set(trials)) == [0, 1]
    assert not list(tmp_path.glob(".*"))   # no temp files left


def test_video_has_every_frame_with_overlays(tmp_path, kinematic_world, scripted):
    world = kinematic_world()
    path = tmp_path / "video" / "trial-0000.mp4"
    record = _trial(world, scripted(lambda t, tid: ("wave", 0.9)), [VideoTrialWriter(path)], 0)
    cap = cv2.VideoCapture(str(path))
    n = 0
    ok, img = cap.read()
    while ok:
        n += 1
        last = img
        ok, img = cap.read()
    assert n == round(record.duration_s * 30)
    assert last.shape == (480, 640, 3) and last.max() > 100   # the black sim frame got drawn on


def test_overlay_draws_boxes_and_skeleton_edges():
    from types import SimpleNamespace

    from sg.core.types import PersonPose, Track

    kp = np.zeros((133, 3), np.float32)
    kp[:, 0], kp[:, 1], kp[:, 2] = np.linspace(100, 500, 133), np.linspace(100, 400, 133), 1.0
    out = SimpleNamespace(people=(), tracks=[Track(3, np.array([50, 50, 200, 400], np.float32), 0.9)],
                          poses=[PersonPose(3, kp, np.zeros(3, np.float32), np.zeros(4, np.float32))])
    img = draw_overlays(np.zeros((480, 640, 3), np.uint8), out, "halt")
    assert img[50, 120].any() and img.sum() > 0
    i, j = SKELETON_EDGES[0]
    mid = ((kp[i, :2] + kp[j, :2]) / 2).astype(int)
    assert img[mid[1] - 1:mid[1] + 2, mid[0] - 1:mid[0] + 2].any()
