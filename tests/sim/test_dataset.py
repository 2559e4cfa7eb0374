"""sim.dataset: windows only from inside the gesture, labels, determinism, the sg-windows/1 file."""

from __future__ import annotations

import numpy as np
import pytest

from sg.types import ORIGINAL_CLASSES
from sg.windows import WindowDataset
from sim.dataset import DatasetConfig, Task, build, frame_spans, main
from sim.motion.recording import save_recording


@pytest.fixture
def recordings(tmp_path, recording_factory, wave_targets):
    """Two 4-second takes on disk: a wave with a 1.5 s stroke, and idle."""
    wave = recording_factory(n=120, label="wave", right_wrist=wave_targets(120), phases=((1.0, 2.5),))
    idle = recording_factory(n=120, label="idle", participant="syn02", phases=((0.5, 3.5),))
    paths = []
    for name, rec in (("wave", wave), ("idle", idle)):
        paths.append(str(save_recording(tmp_path / f"{name}.npz", rec)))
    return paths, wave, idle


def test_frame_spans_use_phases_with_a_margin_and_the_whole_take_for_idle(recordings):
    _, wave, idle = recordings
    assert frame_spans(wave, 0.2) == [(24, 82)]
    assert frame_spans(idle, 0.2) == [(0, 120)]


def _tasks(paths, seed=0):
    return [Task(-1, "", k, seed + k, path=p) for k, p in enumerate(paths)]


def test_build_cuts_windows_inside_the_gesture_only(recordings):
    paths, _, _ = recordings
    ds = build(_tasks(paths), ORIGINAL_CLASSES, DatasetConfig(), workers=1, progress=False)
    wave = ds.label == ORIGINAL_CLASSES.index("wave")
    idle = ds.label == ORIGINAL_CLASSES.index("idle")
    # wave: frames 24..81 (58 frames) -> 6 windows; idle: 120 frames -> 14 windows
    assert wave.sum() == 6 and idle.sum() == 14
    assert ds.body.shape[1:] == (16, 11, 3) and ds.hands.shape[1:] == (16, 42, 3) and ds.face.shape[1:] == (16, 3)
    assert set(ds.subject[idle]) == {"syn02"}
    assert ds.body[..., 2].max() > 0.5  # the person was seen
    assert 0.0 <= ds.meta["detected_fraction"] <= 1.0
    assert ds.meta["windows_per_class"]["wave"] == 6


def test_same_seed_same_windows_and_a_different_seed_differs(recordings, tmp_path):
    paths, _, _ = recordings
    a = build(_tasks(paths), ORIGINAL_CLASSES, workers=1, progress=False)
    b = build(_tasks(paths), ORIGINAL_CLASSES, workers=1, progress=False)
    c = build(_tasks(paths, seed=100), ORIGINAL_CLASSES, workers=1, progress=False)
    for name in ("body", "hands", "face", "label"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.body, c.body)


def test_cli_writes_a_loadable_file(recordings, tmp_path, capsys):
    paths, _, _ = recordings
    out = tmp_path / "ds.npz"
    main(["--recordings", str(tmp_path), "--out", str(out), "--classes", "original", "--workers", "1",
          "--no-progress", "--sensing", "ground-truth"])
    ds = WindowDataset.load(out)
    assert len(ds.label) == 20
    assert ds.meta["sensing"] == "ground-truth"
    assert "wrote" in capsys.readouterr().out


@pytest.mark.slow
def test_parallel_build_equals_serial_build(recordings):
    paths, _, _ = recordings
    serial = build(_tasks(paths), ORIGINAL_CLASSES, workers=1, progress=False)
    parallel = build(_tasks(paths), ORIGINAL_CLASSES, workers=2, progress=False)
    np.testing.assert_array_equal(serial.body, parallel.body)
    np.testing.assert_array_equal(serial.hands, parallel.hands)


def test_ground_truth_sensing_gives_full_confidence(recordings):
    paths, _, _ = recordings
    rendered = build(_tasks(paths), ORIGINAL_CLASSES, DatasetConfig(), workers=1, progress=False)
    exact = build(_tasks(paths), ORIGINAL_CLASSES, DatasetConfig(sensing="ground-truth"), workers=1, progress=False)
    in_frame = exact.body[..., 2] > 0
    assert np.all(exact.body[..., 2][in_frame] == 1.0)
    assert rendered.body[..., 2][in_frame].mean() < 0.95


def test_a_broken_recording_is_named_in_the_error(tmp_path):
    from sim.dataset import DatasetBuildError

    bad = tmp_path / "broken.npz"
    np.savez(bad, joints=np.zeros((3, 5, 3), np.float32))
    with pytest.raises(DatasetBuildError, match="broken.npz"):
        build([Task(-1, "", 0, 0, path=str(bad))], ORIGINAL_CLASSES, workers=1, progress=False)
