"""The greeter CLI: options, and clear errors for bad checkpoints, policies and recordings."""

import numpy as np
import pytest

from scenarios.greeter import GreeterConfig, build_parser, failed_trial, main, recording_specs
from scenarios.metrics import summarize
from scenarios.trial import ProtocolError, TrialSpec, trial_seed
from sim.motion.recording import Recording, save_recording


def test_help_explains_every_option(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--help"])
    text = capsys.readouterr().out
    for flag in ("--participants", "--trials", "--gestures", "--seed", "--workers", "--sensing", "--checkpoint",
                 "--policy", "--recordings", "--rerun", "--video", "--out", "--mine"):
        assert flag in text
    for action in build_parser()._actions:
        assert action.help, f"{action.dest} has no help"


def test_missing_checkpoint_is_a_clear_message(tmp_path, capsys):
    code = main(["--checkpoint", str(tmp_path / "none.safetensors"), "--out", str(tmp_path), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "none.safetensors: file not found" in err and "--checkpoint" in err
    assert not list(tmp_path.iterdir())   # no run folder for a run that never started


def test_incompatible_checkpoint_is_a_clear_message(tmp_path, capsys):
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a checkpoint")
    assert main(["--checkpoint", str(bad), "--out", str(tmp_path / "runs"), "--no-progress"]) == 2
    assert "bad.safetensors cannot be used" in capsys.readouterr().err


def test_bad_options_are_rejected():
    with pytest.raises(ProtocolError, match="--gestures"):
        GreeterConfig(gestures=("dance",))
    with pytest.raises(ProtocolError, match="--workers"):
        GreeterConfig(workers=0)
    with pytest.raises(ProtocolError, match="--sensing"):
        GreeterConfig(sensing="lidar")


def _rec(label, participant):
    joints = np.zeros((30, 133, 3), np.float32)
    joints[:, :, 2] = np.linspace(0.0, 1.7, 133)
    return Recording(joints=joints, fps=30.0, label=label, participant=participant,
                     phases=np.array([[0.2, 0.8]], np.float32), meta={})


def test_recordings_folder_gives_one_trial_per_file(tmp_path):
    for name, label, who in [("a.npz", "wave", "mocap-1"), ("b.npz", "wave", "mocap-1"), ("c.npz", "stop", "mocap-2")]:
        save_recording(tmp_path / name, _rec(label, who))
    specs = recording_specs(GreeterConfig(recordings=str(tmp_path), seed=4))
    assert [(s.participant, s.gesture, s.take) for s in specs] == [("mocap-1", "wave", 0), ("mocap-1", "wave", 1),
                                                                   ("mocap-2", "stop", 0)]
    assert [s.seed for s in specs] == [trial_seed(4, i) for i in range(3)]
    only_stop = recording_specs(GreeterConfig(recordings=str(tmp_path), gestures=("stop",)))
    assert [s.gesture for s in only_stop] == ["stop"]
    save_recording(tmp_path / "mocap-3" / "wave_t00.npz", _rec("wave", "mocap-3"))   # as sim.motion build lays them out
    assert [s.participant for s in recording_specs(GreeterConfig(recordings=str(tmp_path)))][-1] == "mocap-3"


def test_unlabeled_recording_is_rejected_by_name(tmp_path):
    save_recording(tmp_path / "x.npz", _rec("unlabeled", "mocap-1"))
    with pytest.raises(ProtocolError, match=r"x\.npz: field 'label' is 'unlabeled'"):
        recording_specs(GreeterConfig(recordings=str(tmp_path)))


def test_trial_seeds_are_distinct_and_stable():
    seeds = [trial_seed(0, i) for i in range(150)]
    assert len(set(seeds)) == 150 and seeds == [trial_seed(0, i) for i in range(150)]


def test_a_trial_that_raised_is_a_failure_with_its_error():
    spec = TrialSpec(index=7, participant="live03", gesture="come", take=2, recording=_rec("come", "live03"), seed=1)
    r = failed_trial(spec, "WorldPhysicsError: MuJoCo warning", "rendered")
    assert (r.trial, r.gesture, r.take, r.success, r.recognized, r.first_action) == (7, "come", 2, False, "", "")
    assert r.error.startswith("WorldPhysicsError") and not r.closer_than_social
    s = summarize([r])
    assert s["errors"] == 1 and s["groups"]["overall"]["success"] == 0
