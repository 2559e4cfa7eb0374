"""The greeter protocol end to end in the MuJoCo world: determinism, worker count, run folder, rerun."""

import csv
from pathlib import Path

import pytest

from scenarios.greeter import GreeterConfig, main, run_protocol

pytestmark = pytest.mark.slow


def _rows(run_dir: Path):
    with open(run_dir / "trials.csv") as f:
        return list(csv.DictReader(f))


def test_same_seed_same_trials_whatever_the_worker_count(tmp_path, checkpoint):
    base = dict(participants=1, trials=1, gestures=("wave", "stop"), seed=3, checkpoint=checkpoint)
    runs = [run_protocol(GreeterConfig(**base, workers=w, out=str(tmp_path / f"r{k}")), progress=False)[0]
            for k, w in enumerate((1, 1, 2))]
    rows = [_rows(r.path) for r in runs]
    assert len(rows[0]) == 2 and [r["gesture"] for r in rows[0]] == ["wave", "stop"]
    assert rows[0] == rows[1] == rows[2]
    assert all(int(r["n_windows"]) > 0 for r in rows[0])   # perception saw the participant


def test_cli_writes_run_folder_rerun_and_video(tmp_path, checkpoint, capsys):
    from rerun.chunk import RrdReader

    rrd = tmp_path / "out.rrd"
    code = main(["--participants", "1", "--trials", "1", "--gestures", "come", "thumbs_up", "--checkpoint", checkpoint,
                 "--out", str(tmp_path / "runs"), "--rerun", str(rrd), "--video", "--no-progress"])
    out = capsys.readouterr().out
    assert code == 0
    assert "Gesture" in out and "thumbs up" in out and "146/150" in out and "stop -> approach" in out
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert run_dir.name.startswith("greeter-")
    assert {p.name for p in run_dir.iterdir()} >= {"config.json", "trials.csv", "summary.json", "report.md", "video"}
    assert len(_rows(run_dir)) == 2
    assert sorted(p.name for p in (run_dir / "video").iterdir()) == ["trial-0000.mp4", "trial-0001.mp4"]
    reader = RrdReader(str(rrd))
    schema = str(reader.store().schema())
    for entity in ("/robot/head_cam/rgb", "/robot/head_cam/rgb/boxes", "/world/person_0/joints", "/world/robot",
                   "/events/behavior"):
        assert entity in schema, entity
    trials = set()
    for chunk in reader.stream().filter(content="/world/robot", is_static=False).to_chunks():
        trials |= set(chunk.to_record_batch().column("trial").to_pylist())
    assert trials == {0, 1}


class _Behaviour:
    """Observer of what the robot did: every executed command and the base pose, frame by frame."""

    def __init__(self):
        self.frames = []

    def begin_trial(self, spec, world):
        pass

    def on_frame(self, world, frame, output, command):
        state = world.robot.state()
        self.frames.append((round(float(world.t), 6), command.behavior.value if command else "",
                            tuple(round(v, 6) for v in state.base_xy)))

    def end_trial(self, record):
        pass


def test_a_recording_relabelled_or_rephased_gives_the_same_behaviour():
    """Nothing of the recording but its motion reaches the robot: label and phases are the scorer's alone."""
    import dataclasses

    import numpy as np

    from scenarios.trial import TrialConfig, TrialSpec, make_closed_loop
    from sg.core.assets import DEFAULT_CHECKPOINT
    from sg.recognition.recognizer import Recognizer
    from sim.motion.gestures import perform
    from sim.motion.participants import make_pool

    person = make_pool("lab", 1)[0]
    take = perform(person, "phone_call", 0, lead_in_s=0.8, jitter_lead_in=False, tail_s=0.5)
    variants = [take, dataclasses.replace(take, label="stop"),
                dataclasses.replace(take, label="come", phases=np.asarray(take.phases, np.float32) - 0.5)]
    model = Recognizer.from_checkpoint(DEFAULT_CHECKPOINT)
    loop = make_closed_loop(model, sensing="rendered", world_seed=1)
    seen = []
    try:
        for rec in variants:
            log = _Behaviour()
            spec = TrialSpec(index=0, participant="lab-x", gesture=rec.label, take=0, recording=rec, seed=9,
                             distance_m=2.2)
            loop.run(spec, TrialConfig(), [log])
            seen.append(log.frames)
    finally:
        loop.close()
    n = min(len(f) for f in seen)
    assert n > 60
    assert seen[0][:n] == seen[1][:n] == seen[2][:n]
