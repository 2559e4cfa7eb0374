"""python -m sim.motion import: round trip to loadable recordings, the report and sheet, errors, and a replay."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from sim.motion.__main__ import main
from sim.motion.recording import load_recording

_spec = importlib.util.spec_from_file_location("bvh_cases", Path(__file__).with_name("test_import_bvh.py"))
bvh_cases = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bvh_cases)


@pytest.fixture()
def bvh_file(tmp_path) -> Path:
    """A 2 s CMU-style take at 120 fps in centimetres, Y-up."""
    return bvh_cases.write(tmp_path, bvh_cases.posed_clip(frames=241, fps=120.0), "take one.bvh")


def test_import_round_trip_gives_a_loadable_recording_a_report_and_a_sheet(tmp_path, bvh_file, capsys):
    out = tmp_path / "out"
    assert main(["import", str(bvh_file), "--label", "wave", "--participant", "p01", "--out", str(out),
                 "--phases", "0.5:1.5"]) == 0
    rec = load_recording(out / "p01_wave_take_one.npz")
    assert rec.label == "wave" and rec.participant == "p01" and rec.fps == 30.0 and rec.num_frames == 61
    np.testing.assert_allclose(rec.phases, [[0.5, 1.5]])
    assert rec.meta["hands"] == "posed-from-wrist" and rec.meta["rig"] == "cmu" and rec.meta["source_fps"] == 120.0
    assert rec.meta["source"] == "take one.bvh" and "template" in rec.meta["face"]
    report = json.loads((out / "p01_wave_take_one.import.json").read_text())
    assert report["validate_recording"] == {"passed": True}
    assert (report["units"], report["up"], report["frames_in"], report["frames_out"]) == ("cm", "y", 241, 61)
    assert report["bone_lengths"]["left_shoulder-left_elbow"]["median_m"] == pytest.approx(0.28, abs=1e-4)
    assert report["bone_summary"]["max_cv"]["cv"] < 1e-5
    sheet = cv2.imread(str(out / "p01_wave_take_one.sheet.png"))
    assert sheet is not None and sheet.shape[1] >= 1600 and sheet.min() < 100
    assert "p01_wave_take_one.npz" in capsys.readouterr().out


def test_without_phases_a_gesture_gets_the_whole_clip_and_idle_none(tmp_path, bvh_file):
    assert main(["import", str(bvh_file), "--label", "wave", "--participant", "p01", "--out", str(tmp_path), "--no-sheet"]) == 0
    rec = load_recording(tmp_path / "p01_wave_take_one.npz")
    np.testing.assert_allclose(rec.phases, [[0.0, rec.duration]])
    assert main(["import", str(bvh_file), "--label", "idle", "--participant", "p01", "--out", str(tmp_path), "--no-sheet"]) == 0
    assert load_recording(tmp_path / "p01_idle_take_one.npz").phases.shape == (0, 2)


def test_keypoint_json_imports_through_the_cli(tmp_path):
    from sim.motion.gestures import perform
    from sim.motion.participants import make_pool

    joints = perform(make_pool("lab")[0], "stop", 0).joints[:40]
    path = tmp_path / "seq.json"
    path.write_text(json.dumps({"fps": 30, "frames": [{"keypoints": frame.tolist()} for frame in joints]}))
    assert main(["import", str(path), "--label", "stop", "--participant", "p07", "--out", str(tmp_path / "o"),
                 "--smooth", "savgol", "--fps", "15", "--no-sheet"]) == 0
    rec = load_recording(tmp_path / "o" / "p07_stop_seq.npz")
    assert rec.fps == 15.0 and rec.num_frames == 20 and rec.meta["smoothing"] == "savgol"


@pytest.mark.parametrize("argv,message", [
    (["--label", "dance"], "invalid choice: 'dance'"),
    (["--phases", "2"], "expected START:END"),
    (["--fps", "5"], "must be in [10, 240]"),
    (["--units", "furlong"], "invalid choice: 'furlong'"),
])
def test_bad_arguments_are_usage_errors(tmp_path, bvh_file, capsys, argv, message):
    base = {"--label": "wave", "--participant": "p01", "--out": str(tmp_path)}
    args = ["import", str(bvh_file)]
    for key, value in base.items():
        if key not in argv:
            args += [key, value]
    with pytest.raises(SystemExit) as exc:
        main(args + argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_bad_input_exits_2_naming_the_file_and_writes_nothing(tmp_path, bvh_file, capsys):
    broken = tmp_path / "broken.bvh"
    broken.write_text(bvh_file.read_text().replace("Frames: 241", "Frames: 240"))
    out = tmp_path / "out"
    assert main(["import", str(bvh_file), str(broken), "--label", "wave", "--participant", "p01", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "broken.bvh: line" in err and "Frames: says 240" in err
    assert not out.exists() or not list(out.glob("*.npz"))          # the good file is not half-written either
    assert main(["import", str(tmp_path / "nope.bvh"), "--label", "wave", "--participant", "p01", "--out", str(out)]) == 2
    assert "nope.bvh: no such file" in capsys.readouterr().err
    assert main(["import", str(bvh_file), "--label", "wave", "--participant", "p01", "--out", str(out),
                 "--phases", "1:9"]) == 2
    assert "field 'phases': 1:9 ends after the clip" in capsys.readouterr().err
    assert main(["import", str(bvh_file), "--label", "wave", "--participant", "p01", "--out", str(out),
                 "--rig", str(tmp_path / "missing.toml")]) == 2
    assert "missing.toml: no such joint-map file" in capsys.readouterr().err


def test_a_broken_joint_map_names_its_field(tmp_path, bvh_file, capsys):
    rig = tmp_path / "mine.toml"
    rig.write_text('name = "mine"\n[keypoints]\nleft_shoulder = "LeftArm"\n[frames]\nhead = "Head"\n')
    assert main(["import", str(bvh_file), "--label", "wave", "--participant", "p01", "--out", str(tmp_path),
                 "--rig", str(rig)]) == 2
    assert "mine.toml: field 'keypoints.right_shoulder': missing" in capsys.readouterr().err
    rig.write_text('name = "mine"\n[keypoints]\nleft_elbw = "LeftForeArm"\n')
    assert main(["import", str(bvh_file), "--label", "wave", "--participant", "p01", "--out", str(tmp_path),
                 "--rig", str(rig)]) == 2
    assert "field 'keypoints.left_elbw': not a COCO-WholeBody keypoint" in capsys.readouterr().err


def test_video_without_its_module_exits_2_with_a_clear_message(tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "sim.motion.importers.video", None)   # as if the module were absent
    assert main(["import", "--video", str(tmp_path / "clip.mp4"), "--label", "wave", "--participant", "p01",
                 "--out", str(tmp_path)]) == 2
    assert "video import is not available" in capsys.readouterr().err


def test_video_goes_through_import_video_with_the_cli_options(tmp_path, monkeypatch):
    import sys
    import types

    from sim.motion.gestures import perform
    from sim.motion.participants import make_pool

    calls = []

    def import_video(path, label, *, participant, fps, smoothing):
        calls.append((path, label, participant, fps, smoothing))
        rec = perform(make_pool("lab")[0], label, 0, fps=fps)
        return rec, {"source_format": "video", "source_fps": 25.0, "hands": "measured"}

    monkeypatch.setitem(sys.modules, "sim.motion.importers.video", types.SimpleNamespace(import_video=import_video))
    clip = tmp_path / "clip.mp4"
    assert main(["import", "--video", str(clip), "--label", "wave", "--participant", "p03", "--out", str(tmp_path / "o"),
                 "--smooth", "oneeuro", "--phases", "0.5:1.0", "--no-sheet"]) == 0
    assert calls == [(str(clip), "wave", "p03", 30.0, "oneeuro")]
    rec = load_recording(tmp_path / "o" / "p03_wave_clip.npz")
    np.testing.assert_allclose(rec.phases, [[0.5, 1.0]])
    report = json.loads((tmp_path / "o" / "p03_wave_clip.import.json").read_text())
    assert report["source_format"] == "video" and report["validate_recording"]["passed"]


def test_an_imported_recording_loads_in_the_greeter_and_replays_in_the_world(tmp_path, bvh_file):
    from scenarios.greeter import GreeterConfig, recording_specs
    from sim.world import PersonSpec, World, WorldConfig

    out = tmp_path / "recs"
    assert main(["import", str(bvh_file), "--label", "wave", "--participant", "p01", "--out", str(out), "--no-sheet"]) == 0
    specs = recording_specs(GreeterConfig(recordings=str(out), gestures=("wave",)))
    assert [(s.participant, s.gesture) for s in specs] == [("p01", "wave")]
    rec = specs[0].recording
    config = WorldConfig(sensing="ground-truth", width=160, height=120, robot_dynamics=False, lidar=None)
    with World(config, seed=0) as world:
        world.reset([PersonSpec(rec, distance=2.0, bearing=0.0)])
        for _ in range(10):
            world.step()
        seen = world.keypoints_3d(0)
        frame = world.camera.read()
    assert seen.shape == (133, 3) and np.all(np.isfinite(seen)) and frame is not None
    # The person stands 2 m in front of the robot, facing it, at the recording's own height.
    assert abs(np.linalg.norm(seen[[15, 16], :2].mean(0) - world.base_xy()) - 2.0) < 0.15
    assert abs(seen[:, 2].max() - rec.joints[:, :, 2].max()) < 0.05
    robot = np.array([*world.base_xy(), seen[0, 2]])
    assert np.linalg.norm(seen[0] - robot) < np.linalg.norm(0.5 * (seen[3] + seen[4]) - robot) - 0.05   # nose toward it
    bone = np.linalg.norm(seen[7] - seen[5])
    assert bone == pytest.approx(0.28, abs=1e-3)
