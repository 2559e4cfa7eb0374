"""sim.dataset: windows from whole recordings, the labelling rule (gesture span, 50% boundary),
idle subsampling, clip ids, exact lead-ins, determinism, the sg-windows/1 file."""

from __future__ import annotations


import numpy as np
import pytest

import sim.dataset as dataset_module
from sg.core import skeleton as sk
from sg.core.types import ALL_CLASSES, ORIGINAL_CLASSES
from sg.recognition.windows import WindowDataset
from sim.dataset import (DatasetConfig, Task, build, gesture_spans, in_span, keep_idle, lead_in_of, main,
                         make_tasks, window_labels)
from sim.motion.recording import save_recording


@pytest.fixture
def recordings(tmp_path, recording_factory, wave_targets):
    """Two 4-second takes on disk: a wave with a 1.5 s stroke (phases only), and idle."""
    wave = recording_factory(n=120, label="wave", right_wrist=wave_targets(120), phases=((1.0, 2.5),))
    idle = recording_factory(n=120, label="idle", participant="syn02", phases=((0.5, 3.5),))
    paths = []
    for name, rec in (("wave", wave), ("idle", idle)):
        paths.append(str(save_recording(tmp_path / f"{name}.npz", rec)))
    return paths, wave, idle


def test_gesture_span_from_segments_else_phases_with_the_margin(recordings, recording_factory):
    _, wave, idle = recordings
    assert gesture_spans(wave, 0.2) == [pytest.approx((0.8, 2.7))]     # no segments: phases +- margin
    assert gesture_spans(idle, 0.2) == []                               # idle takes: idle throughout
    seg = recording_factory(n=120, label="stop", phases=((1.4, 2.0),))
    seg.meta["segments"] = {"onset": [1.0, 1.4], "stroke": [1.4, 2.0], "hold": [2.0, 2.2], "retraction": [2.2, 2.6]}
    assert gesture_spans(seg, 0.2) == [(1.0, 2.6)]                       # segments: onset start .. retraction end
    bare = recording_factory(n=60, label="wave", phases=())
    assert gesture_spans(bare, 0.2) == [(0.0, float("inf"))]             # nothing marks it: all gesture


def test_window_label_rule_and_the_half_boundary():
    T = 16
    for inside, gesture in ((0, False), (1, False), (7, False), (8, True), (9, True), (16, True)):
        mask = np.zeros(T, bool)
        mask[T - inside:] = True
        is_g, counts = window_labels(mask, T, 8)
        assert counts.tolist() == [inside] and is_g.tolist() == [gesture], inside
    # a constructed take at 30 fps: 1.0 s lead-in, span [1.0, 2.6) s = frames 30..77, 4 s long
    mask = in_span(np.arange(120) / 30.0, [(1.0, 2.6)])
    assert mask.sum() == 48 and mask[30] and mask[77] and not mask[29] and not mask[78]
    is_g, counts = window_labels(mask, T, 8)
    assert len(is_g) == 14
    assert counts.tolist() == [0, 0, 2, 10, 16, 16, 16, 16, 14, 6, 0, 0, 0, 0]
    assert is_g.tolist() == [False, False, False, True, True, True, True, True, True, False, False, False, False, False]
    keep = keep_idle(counts, is_g, T, 1, seed=5)
    assert keep[2] and keep[9]                         # transitions (onset, end of retraction) are always kept
    assert not keep[is_g].any() and int(keep[counts == 0].sum()) == 1   # one wholly idle window
    assert np.array_equal(keep, keep_idle(counts, is_g, T, 1, seed=5))
    assert int(keep_idle(counts, is_g, T, 0, seed=5)[counts == 0].sum()) == 0
    assert int(keep_idle(counts, is_g, T, 99, seed=5).sum()) == int((~is_g).sum())


def _tasks(paths, seed=0):
    return [Task(-1, "", k, seed + k, path=p) for k, p in enumerate(paths)]


def test_build_windows_whole_recordings_with_per_part_clip_ids(recordings):
    paths, _, _ = recordings
    ds = build(_tasks(paths), ORIGINAL_CLASSES, DatasetConfig(), workers=1, progress=False)
    wave = ds.label == ORIGINAL_CLASSES.index("wave")
    idle = ds.label == ORIGINAL_CLASSES.index("idle")
    # wave: span [0.8, 2.7) s = frames 24..80 of 120 -> windows at 16..72 have >= 8 frames in it (8 windows);
    # its idle windows: the transition at 80 (1 frame in the span) + 1 wholly idle; the idle take: 14 windows
    assert wave.sum() == 8 and idle.sum() == 14 + 2
    assert set(ds.clip[wave]) == {"wave"} and set(ds.clip[idle]) == {"idle", "wave#idle"}
    assert int((ds.clip == "wave#idle").sum()) == 2
    assert ds.body.shape[1:] == (16, 11, 3) and ds.hands.shape[1:] == (16, 42, 3) and ds.face.shape[1:] == (16, 3)
    assert set(ds.subject[ds.clip == "idle"]) == {"syn02"}
    assert ds.body[..., 2].max() > 0.5  # the person was seen
    assert 0.0 <= ds.meta["detected_fraction"] <= 1.0
    assert ds.meta["windows_per_class"]["wave"] == 8 and ds.meta["windows_per_class"]["idle"] == 16
    assert ds.meta["idle_windows"] == {"idle_take": 14, "transition": 1, "lead_in_tail": 1, "dropped": 4}
    assert "at least half" in ds.meta["label_rule"] and ds.meta["idle_rule"]
    every = build(_tasks(paths), ORIGINAL_CLASSES, DatasetConfig(idle_per_take=99), workers=1, progress=False)
    assert int((every.clip == "wave#idle").sum()) == 6 and every.meta["idle_windows"]["dropped"] == 0


def test_generated_takes_get_an_exact_lead_in_from_the_task_seed():
    tasks = make_tasks("lab", ALL_CLASSES, 2, 0, participants=1)
    leads = [lead_in_of(t) for t in tasks]
    assert all(0.5 <= x <= 3.0 for x in leads) and len(set(leads)) == len(leads)
    assert leads == [lead_in_of(t) for t in make_tasks("lab", ALL_CLASSES, 2, 0, participants=1)]
    assert lead_in_of(Task(0, "wave", 0, 1, lead_in_s=1.25)) == 1.25
    wave = next(t for t in tasks if t.gesture == "wave")
    rec = dataset_module._recording(wave, DatasetConfig())
    assert rec.meta["segments"]["onset"][0] == pytest.approx(lead_in_of(wave), abs=1e-4)   # not jittered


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
          "--no-progress", "--sensing", "ground-truth", "--avatar", "mesh"])
    ds = WindowDataset.load(out)
    assert len(ds.label) == 8 + 2 + 14
    assert ds.meta["sensing"] == "ground-truth"
    assert ds.meta["avatar"] == ds.meta["config"]["avatar"] == "mesh"     # the world drew mesh people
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


def test_hands_option_replaces_only_the_hands_of_generated_takes(tmp_path, capsys):
    measured, forearm = (make_tasks("lab", ALL_CLASSES, 1, 0, participants=1, hands=h) for h in ("measured", "forearm"))
    assert all(t.hands == "forearm" for t in forearm)
    come_m = next(t for t in measured if t.gesture == "come")
    come_f = next(t for t in forearm if t.gesture == "come")
    a, b = (dataset_module._recording(t, DatasetConfig()) for t in (come_m, come_f))
    body = slice(0, sk.LEFT_HAND_OFFSET)   # body, feet and face keypoints come before the hands
    np.testing.assert_array_equal(a.joints[:, body], b.joints[:, body])
    assert not np.allclose(a.joints[:, body.stop:], b.joints[:, body.stop:], atol=1e-3)
    assert b.meta["hands"].startswith("posed from the wrist (forearm)")
    with pytest.raises(SystemExit) as exc:
        main(["--recordings", str(tmp_path), "--out", str(tmp_path / "x.npz"), "--hands", "forearm"])
    assert exc.value.code == 2 and "--hands" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()


def test_the_fitted_noise_model_changes_the_keypoints_and_is_recorded(recordings, tmp_path):
    paths, _, _ = recordings
    modelled = build(_tasks(paths), ORIGINAL_CLASSES, workers=1, progress=False)
    fitted = build(_tasks(paths), ORIGINAL_CLASSES, DatasetConfig(noise_model="fitted"), workers=1, progress=False)
    assert fitted.meta["config"]["noise_model"] == "fitted" and modelled.meta["config"]["noise_model"] == "modelled"
    assert fitted.body.shape == modelled.body.shape and not np.allclose(fitted.body, modelled.body)
