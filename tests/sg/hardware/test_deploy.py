"""``python -m sg.hardware.deploy`` end to end on a recorded video, tiny ONNX models, a small checkpoint and a dry-run G1."""

from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest

pytest.importorskip("onnxruntime")

from sg.core.types import Behavior, Command  # noqa: E402
from sg.hardware.deploy import main  # noqa: E402
from sg.runtime.backends import POLICIES, BackendConfig, BackendError, create  # noqa: E402

N_FRAMES = 40


@pytest.fixture(scope="module")
def session_video(tmp_path_factory):
    """A red 640x480 session: the fake detector sees one person in every frame."""
    path = tmp_path_factory.mktemp("video") / "session.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
    for i in range(N_FRAMES):
        bgr = np.zeros((480, 640, 3), np.uint8)
        bgr[..., 2] = 255
        bgr[10:20, 10 + i:20 + i] = 0  # a little motion
        writer.write(bgr)
    writer.release()
    return path


class EagerPolicy:
    """Approaches the target at its first prediction: a policy backend added by one registry line."""

    def __init__(self):
        self.done = False

    def reset(self):
        self.done = False

    def decide(self, obs, now):
        p = obs.target_person
        if self.done or p is None or p.prediction is None:
            return None
        self.done = True
        return Command(Behavior.APPROACH, now, p.track_id, p.distance, reason="eager")


@pytest.fixture()
def eager_policy(monkeypatch):
    monkeypatch.setitem(POLICIES, "eager", lambda config, ctx: EagerPolicy())
    return "eager"


def _args(video, yolo, rtmw, ckpt, out, *extra):
    return ["--camera", str(video), "--det-model", str(yolo), "--pose-model", str(rtmw), "--checkpoint", str(ckpt),
            "--out", str(out), "--dry-run", "--no-progress", "--cpu", "--threads", "1", *extra]


def _run_folder(out):
    (folder,) = list(out.iterdir())
    return folder


def test_deploy_replays_a_video_and_writes_the_run_folder(tmp_path, session_video, yolo_path, rtmw_path, checkpoint):
    out = tmp_path / "runs"
    assert main(_args(session_video, yolo_path, rtmw_path, checkpoint, out, "--mine")) == 0
    folder = _run_folder(out)
    assert folder.name.startswith("deploy-")
    for name in ("config.json", "commands.csv", "frames.csv", "summary.json", "report.md"):
        assert (folder / name).is_file(), name
    config = json.loads((folder / "config.json").read_text())
    assert config["backends"]["policy"] == "conservative" and config["backends"]["robot"] == "g1-dry-run"
    assert config["policy_params_resolved"]["threshold"] == 0.7 and config["dry_run"] is True
    with open(folder / "frames.csv") as f:
        frames = list(csv.DictReader(f))
    assert len(frames) == N_FRAMES
    assert all(int(r["tracks"]) <= 1 for r in frames) and sum(int(r["tracks"]) for r in frames) > N_FRAMES // 2
    assert sum(int(r["predictions"]) for r in frames) >= 2  # windows of 16 frames, stride 8
    assert [float(r["t"]) for r in frames[:3]] == pytest.approx([0.0, 1 / 30, 2 / 30])  # the file's clock
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["frames"] == N_FRAMES and summary["dropped_frames"] == 0
    assert summary["latency"]["total"]["median_ms"] > 0
    assert "dry run" in (folder / "report.md").read_text()
    assert (folder / "segments").is_dir()


def test_a_registered_policy_drives_the_dry_run_robot_deterministically(tmp_path, session_video, yolo_path, rtmw_path,
                                                                          checkpoint, eager_policy, caplog):
    caplog.set_level("INFO", logger="sg.hardware.g1")
    runs = []
    for k in range(2):
        out = tmp_path / f"runs{k}"
        assert main(_args(session_video, yolo_path, rtmw_path, checkpoint, out, "--policy", eager_policy)) == 0
        runs.append((_run_folder(out) / "commands.csv").read_text())
    assert runs[0] == runs[1]  # a replayed session gives the same commands
    rows = list(csv.DictReader(runs[0].splitlines()))
    assert [r["behavior"] for r in rows] == ["approach"] and rows[0]["reason"] == "eager"
    assert "dry-run move(" in caplog.text       # the approach went to the (dry-run) SDK link
    assert "dry-run stop_move()" in caplog.text  # and the exit stopped the base


def test_missing_model_file_is_a_clear_error(tmp_path, session_video, rtmw_path, checkpoint, capsys):
    rc = main(_args(session_video, tmp_path / "absent.onnx", rtmw_path, checkpoint, tmp_path / "runs"))
    assert rc == 2
    err = capsys.readouterr().err
    assert "absent.onnx" in err and "yolo export" in err
    assert not (tmp_path / "runs").exists()  # nothing was started


def test_policy_errors_name_the_problem(tmp_path, session_video, yolo_path, rtmw_path, checkpoint, capsys):
    with pytest.raises(BackendError, match=r"BackendConfig.policy: unknown backend 'nope'; registered: .*conservative"):
        create("policy", "nope", BackendConfig())
    rc = main(_args(session_video, yolo_path, rtmw_path, checkpoint, tmp_path / "runs",
                    "--policy-params", str(tmp_path / "none.json")))
    assert rc == 2 and "none.json: file not found" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_policy_params_file_reaches_the_policy(tmp_path):
    from sg.control.conservative import ConservativeParams

    path = tmp_path / "params.json"
    ConservativeParams(threshold=0.9, cooldown_s=3.0).save(path)
    policy = create("policy", "conservative", BackendConfig(policy_params=str(path)))
    assert policy.params.threshold == 0.9 and policy.params.cooldown_s == 3.0


def test_help_explains_every_option(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    for flag in ("--camera", "--det-model", "--pose-model", "--policy", "--dry-run", "--interface", "--mine"):
        assert flag in text
