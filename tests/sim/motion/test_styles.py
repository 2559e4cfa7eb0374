"""The held-out style split: every drawn style is known, and each mode performs what it says."""

from __future__ import annotations

import numpy as np
import pytest

from sim.motion.gestures import perform
from sim.motion.participants import POOL_SIZES, make_pool
from sim.motion.styles import HELD_OUT, STYLE_CHOICES, restyle


def test_the_table_knows_every_style_the_pools_draw():
    for pool in POOL_SIZES:
        for person in make_pool(pool):
            for gesture, (key, choices) in STYLE_CHOICES.items():
                assert person.style[key] in choices, (person.participant_id, key)
    assert all(HELD_OUT[g] in choices for g, (_, choices) in STYLE_CHOICES.items())


def test_the_modes_restyle_only_what_they_say():
    lab10 = make_pool("lab")[9]            # scratches the side of the head: the held-out scratch style
    assert lab10.style["scratch"] == HELD_OUT["scratch_head"]
    assert restyle(lab10, "scratch_head", "natural", 0) is lab10
    moved = {restyle(lab10, "scratch_head", "without-held-out", s).style["scratch"] for s in range(20)}
    assert moved == {"top", "back"}       # another style, drawn from the take's seed
    assert restyle(lab10, "scratch_head", "without-held-out", 3) == restyle(lab10, "scratch_head", "without-held-out", 3)
    assert restyle(lab10, "wave", "without-held-out", 0) is lab10    # a forearm wave is not held out
    assert restyle(lab10, "wave", "held-out", 0).style["wave"] == "wrist"
    assert restyle(lab10, "idle", "held-out", 0) is lab10 and restyle(lab10, "handshake", "held-out", 0) is lab10
    assert restyle(lab10, "wave", "held-out", 0).style["scratch"] == "side"   # only the gesture's own style moves
    with pytest.raises(ValueError, match="unknown mode"):
        restyle(lab10, "wave", "unseen", 0)


def test_any_draws_every_style_of_a_gesture_from_the_takes_seed():
    """A training set in "any" shows every style, also those no lab person has (the side scratch of lab10 only)."""
    lab01 = make_pool("lab")[0]
    for gesture, (key, choices) in STYLE_CHOICES.items():
        drawn = [restyle(lab01, gesture, "any", seed).style[key] for seed in range(40)]
        assert set(drawn) == set(choices), gesture
        assert drawn == [restyle(lab01, gesture, "any", seed).style[key] for seed in range(40)]
    assert restyle(lab01, "idle", "any", 0) is lab01


def test_a_held_out_style_is_motion_the_other_styles_do_not_make():
    person = make_pool("lab")[0]           # stops with the palm at the chest
    assert person.style["stop"] == "chest"
    chest = perform(person, "stop", 0)
    face = perform(restyle(person, "stop", "held-out", 0), "stop", 0)
    stroke = lambda rec: rec.joints[int(rec.meta["segments"]["hold"][0] * rec.fps)]  # noqa: E731
    wrist_z = lambda rec: max(stroke(rec)[:, 2][[9, 10]])  # noqa: E731  (COCO wrists 9, 10)
    assert wrist_z(face) > wrist_z(chest) + 0.15


def test_the_dataset_performs_the_split_it_is_asked_for():
    from sim.dataset import _recording, make_tasks

    tasks = make_tasks("lab", ("scratch_head", "idle"), 1, 0, participants=10, styles="held-out")
    assert {t.styles for t in tasks} == {"held-out"}
    rec = _recording(next(t for t in tasks if t.gesture == "scratch_head" and t.participant == 0), None)
    assert rec.meta["style"]["scratch"] == "side"


def test_the_dataset_cli_refuses_styles_for_recording_files(tmp_path, capsys):
    from sim.dataset import main

    with pytest.raises(SystemExit) as exc:
        main(["--recordings", str(tmp_path), "--styles", "held-out", "--out", str(tmp_path / "x.npz")])
    assert exc.value.code == 2 and "--styles" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()
