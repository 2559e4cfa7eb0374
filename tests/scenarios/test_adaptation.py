"""scenarios.adaptation: continuous deployment sessions, their ground truth, and the Table 4 layout."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from scenarios.adaptation import (PAPER_TABLE4, AdaptationProtocolConfig, format_table4, merge_intervals,
                                  plan_sessions, session_recording, take_intervals)
from sg.core.types import ALL_CLASSES


def test_take_intervals_put_idle_around_the_gesture():
    rec = SimpleNamespace(duration=6.0, meta={"segments": {"onset": [1.1, 1.5], "stroke": [1.5, 3.0], "hold": [3.0, 3.5],
                                                            "retraction": [3.5, 4.2]}})
    assert take_intervals(rec, "salute", offset=10.0) == [(10.0, 11.1, "idle"), (11.1, 14.2, "salute"), (14.2, 16.0, "idle")]
    assert take_intervals(rec, "idle") == [(0.0, 6.0, "idle")]
    assert merge_intervals([(0, 1, "idle"), (1, 2, "idle"), (2, 3, "wave"), (3, 4, "idle")]) == [
        (0, 2, "idle"), (2, 3, "wave"), (3, 4, "idle")]


def test_session_is_one_continuous_valid_recording_with_its_ground_truth():
    from sim.motion.participants import make_pool

    person = make_pool("adapt")[0]
    rec, truth = session_recording(person, ("wave", "salute", "idle"), take=0)
    assert rec.label == "unlabeled" and rec.participant == person.participant_id
    assert truth[-1][1] == pytest.approx(rec.duration, abs=1e-6)
    assert [lab for _, _, lab in truth if lab != "idle"] == ["wave", "salute"]
    assert all(b <= c + 1e-6 for (_, b, _), (c, _, _) in zip(truth, truth[1:]))  # in order, no overlap
    # Continuous across the seams between takes: the joints move there no more than while standing idle.
    from sim.motion.gestures import perform

    n1 = perform(person, "wave", 0).num_frames
    n2 = perform(person, "salute", 0).num_frames
    step = np.linalg.norm(np.diff(rec.joints, axis=0), axis=-1).max(axis=1)
    assert step[n1 - 1] < 0.03 and step[n1 + n2 - 1] < 0.03


def test_sessions_are_planned_deterministically(tmp_path):
    (tmp_path / "r.npz").write_bytes(b"")
    cfg = AdaptationProtocolConfig(base="b", rehearsal=str(tmp_path / "r.npz"), participants=2, deploy_takes=2)
    a, b = plan_sessions(cfg), plan_sessions(cfg)
    assert a == b and len(a) == 4 and len({s.session_id for s in a}) == 4
    assert all(sorted(s.gestures) == sorted(ALL_CLASSES) for s in a)
    assert a[0].gestures != a[1].gestures and all(2.0 <= s.distance_m <= 2.5 for s in a)


def test_table4_layout_has_ours_and_the_paper_side_by_side():
    m = lambda a, f, o, n: {"clips": 40, "accuracy": a, "macro_f1": f, "original_accuracy": o, "new_accuracy": n}  # noqa: E731
    results = {
        "test": {"base": m(0.7, 0.6, 1.0, 0.0), "fine_tuned": m(0.9, 0.85, 0.95, 0.8)},
        "counts": {"sessions": 10, "session_seconds": 480.0, "segments": 30, "clips_proposed": 90, "clips_kept": 25,
                   "labels_rejected": 2, "pseudo_clips": 23, "pseudo_windows": 180},
        "config": {"min_clip_s": 3.0},
        "gate": {"passed": True, "reasons": []},
    }
    text = format_table4(results)
    assert "| Overall 10-class clip accuracy | 70.0 | 90.0 | +20.0 | 64.6 | 87.9 | +23.3 |" in text
    assert "| New 3-class clip accuracy | - | 80.0 | - | - | 67.6 | - |" in text
    assert "| Original 7-class clip accuracy | 100.0 | 95.0 | -5.0 | 98.5 | 98.5 | +0.0 |" in text
    assert "90 single-action clips proposed, 25 kept" in text and "(paper: 271 -> 71)" in text
    assert "10 deployment sessions (480 s) -> 30 uncertain segments" in text
    assert PAPER_TABLE4["macro_f1"] == (56.7, 88.5)


def test_test_people_come_from_their_own_pool_and_never_deploy(tmp_path, monkeypatch):
    import sim.dataset
    from scenarios.adaptation import build_test_set
    from scenarios.trial import ProtocolError

    (tmp_path / "r.npz").write_bytes(b"")
    cfg = AdaptationProtocolConfig(base="b", rehearsal=str(tmp_path / "r.npz"), participants=5, deploy_takes=1)
    assert cfg.test_participants == 5   # the paper's five subjects not used for fine-tuning
    assert sorted({s.participant for s in plan_sessions(cfg)}) == [0, 1, 2, 3, 4]   # every adapt person deploys
    seen = {}

    def fake_build(tasks, classes, dataset_config, **kw):
        seen.update(tasks=tasks, meta=kw["meta"])
        raise RuntimeError("stop here")

    monkeypatch.setattr(sim.dataset, "build", fake_build)
    with pytest.raises(RuntimeError, match="stop here"):
        build_test_set(cfg, progress=False)
    assert {t.pool for t in seen["tasks"]} == {"heldout"} and {t.participant for t in seen["tasks"]} == set(range(5))
    assert seen["meta"]["pool"] == "heldout" and "never deployed" in seen["meta"]["role"]
    later = AdaptationProtocolConfig(base="b", rehearsal=str(tmp_path / "r.npz"), deploy_takes=2, test_participants=0)
    with pytest.raises(RuntimeError, match="stop here"):
        build_test_set(later, progress=False)
    assert {t.pool for t in seen["tasks"]} == {"adapt"} and {t.take for t in seen["tasks"]} == {2, 3}
    with pytest.raises(ProtocolError, match="test-participants"):
        AdaptationProtocolConfig(base="b", rehearsal=str(tmp_path / "r.npz"), test_participants=6)


def test_table4_says_when_fine_tuning_did_not_run():
    m = {"clips": 20, "accuracy": 0.35, "macro_f1": 0.28, "original_accuracy": 0.5, "new_accuracy": 0.0}
    results = {"test": {"base": m, "fine_tuned": None},
               "counts": {"sessions": 2, "session_seconds": 101.4, "segments": 20, "clips_proposed": 39, "clips_kept": 2,
                          "labels_rejected": 0, "pseudo_clips": 2, "pseudo_windows": 20},
               "config": {"min_clip_s": 3.0},
               "gate": {"passed": False, "ran": False, "reasons": ["no window of the added classes"]}}
    text = format_table4(results)
    assert "| Overall 10-class clip accuracy | 35.0 | - | - | 64.6 | 87.9 | +23.3 |" in text
    assert text.endswith("gate: not run: no window of the added classes")


def test_deployment_gestures_are_sustained_within_the_configured_range(tmp_path):
    from sim.motion.participants import make_pool

    (tmp_path / "r.npz").write_bytes(b"")
    cfg = AdaptationProtocolConfig(base="b", rehearsal=str(tmp_path / "r.npz"), participants=1, deploy_takes=1,
                                   sustain_s=1.0)
    (session,) = plan_sessions(cfg)
    assert len(session.sustain_s) == len(session.gestures) and all(0 <= x <= 1.0 for x in session.sustain_s)
    person = make_pool("adapt")[0]
    gestures = session.gestures[:2]
    lab, lab_truth = session_recording(person, gestures, 0)
    held, held_truth = session_recording(person, gestures, 0, sustain_s=(0.8, 0.4))
    assert held.duration == pytest.approx(lab.duration + 1.2, abs=0.1)
    span = lambda truth, g: sum(b - a for a, b, lab in truth if lab == g)  # noqa: E731
    for g, extra in zip(gestures, (0.8, 0.4)):
        if g != "idle":
            assert span(held_truth, g) == pytest.approx(span(lab_truth, g) + extra, abs=0.05)


def test_uncertain_moments_whose_clips_would_overlap_merge_by_default(tmp_path):
    (tmp_path / "r.npz").write_bytes(b"")
    cfg = AdaptationProtocolConfig(base="b", rehearsal=str(tmp_path / "r.npz"), context_s=2.0)
    assert cfg.merge_gap_s == 2.0
    assert AdaptationProtocolConfig(base="b", rehearsal=str(tmp_path / "r.npz"), merge_gap_s=0.0).merge_gap_s == 0.0


@pytest.mark.slow
def test_protocol_runs_end_to_end_and_resumes_without_redoing_finished_work(tmp_path, monkeypatch):
    """One short deployment session of the shipped 7-class model, labelled, verified, a 1-epoch fine-tune."""
    import json

    import scenarios.adaptation as protocol
    from scenarios.trial import ProtocolError
    from sim.dataset import DatasetConfig, build, make_tasks
    from sg.core.types import ORIGINAL_CLASSES

    rehearsal = build(make_tasks("lab", ORIGINAL_CLASSES, 1, 0, participants=1), ORIGINAL_CLASSES,
                      DatasetConfig(sensing="ground-truth"), workers=1, progress=False)
    rehearsal.save(tmp_path / "lab.npz")
    cfg = AdaptationProtocolConfig(base="assets/models/base7.safetensors", rehearsal=str(tmp_path / "lab.npz"),
                                   participants=1, deploy_takes=1, test_takes=1, test_participants=1,
                                   sensing="ground-truth", epochs=1, freeze_epochs=1, rehearsal_clips=2,
                                   out=str(tmp_path / "runs"))
    folder, first = protocol.run(cfg, progress=False)
    c = first["counts"]
    assert c["sessions"] == 1 and c["segments"] >= 1 and c["clips_kept"] <= c["clips_proposed"]
    assert c["labels_rejected"] + c["labels_accepted"] == c["clips_kept"]
    assert first["test"]["base"]["clips"] == 10 and first["test"]["base"]["new_accuracy"] == 0.0  # it lacks them
    for name in ("config.json", "sessions.json", "ground_truth.json", "pseudo.npz", "test.npz", "adaptation.json",
                 "adaptation.md"):
        assert (folder / name).is_file(), name
    assert json.loads((folder / "adaptation.json").read_text())["counts"] == c

    # Resumed: the finished deployment is not run again and nothing is labelled twice.
    monkeypatch.setattr(protocol, "run_sessions", lambda *a, **k: pytest.fail("deployment ran again"))
    _, again = protocol.run(cfg, progress=False, resume=folder)
    assert again["counts"] == c and again["resumed"] and again["test"]["base"] == first["test"]["base"]
    with pytest.raises(ProtocolError, match="seed"):
        protocol.run(AdaptationProtocolConfig(**{**cfg.__dict__, "seed": 1}), progress=False, resume=folder)

    # Other fine-tuning settings: the same deployment is fine-tuned again, the earlier fine-tune kept aside.
    _, refit = protocol.run(AdaptationProtocolConfig(**{**cfg.__dict__, "rehearsal_clips": 3}), progress=False,
                            resume=folder)
    assert refit["counts"]["pseudo_clips"] == c["pseudo_clips"] and refit["config"]["rehearsal_clips"] == 3
    saved = json.loads((folder / "config.json").read_text())
    assert saved["rehearsal_clips"] == 3 and saved["earlier_fine_tunes"][0]["rehearsal_clips"] == 2
    assert len(list(folder.glob("adaptation.json.before-*"))) == 1


def test_table4_marks_a_candidate_the_gate_refused():
    m = lambda a: {"clips": 100, "accuracy": a, "macro_f1": a, "original_accuracy": a, "new_accuracy": a}  # noqa: E731
    results = {"test": {"base": m(0.7), "fine_tuned": m(0.9), "fine_tuned_installable": False},
               "counts": {"sessions": 30, "session_seconds": 1744.4, "segments": 127, "clips_proposed": 451,
                          "clips_kept": 138, "labels_rejected": 6, "pseudo_clips": 132, "pseudo_windows": 1653},
               "config": {"min_clip_s": 3.0},
               "gate": {"passed": False, "reasons": ["original-class accuracy dropped 1.1 points"]}}
    text = format_table4(results)
    assert "| Overall 10-class clip accuracy | 70.0 | 90.0 | +20.0 |" in text
    assert "the candidate the gate REFUSED" in text and "gate: REFUSED: original-class accuracy dropped" in text
    results["test"]["fine_tuned_installable"] = True
    assert "REFUSED" not in format_table4({**results, "gate": {"passed": True, "reasons": []}})


def test_a_deployment_session_runs_the_robots_loop_with_the_miner_and_the_robot_holds_still(tmp_path, monkeypatch):
    import scenarios.adaptation as protocol
    from scenarios.adaptation import Session
    from sg.runtime.loop import GreeterLoop
    from sg.adaptation.segments.miner import SegmentMiner
    from sg.core.types import Behavior

    passes = []   # the miner of the loop that made each pass
    step = GreeterLoop.step
    monkeypatch.setattr(GreeterLoop, "step", lambda self: passes.append(self.miner) or step(self))
    protocol._init_session_worker("assets/models/base7.safetensors", "ground-truth", str(tmp_path / "segments"),
                                  1.0, 1.0, 1)
    try:
        row = protocol._run_session(Session("session-000", 0, 0, ("come",), 5, 2.2, (0.0,)))
        robot = protocol._WORKER["loop"].world.robot.state()
    finally:
        protocol._WORKER["loop"].close()
        protocol._WORKER["store"].close()
        protocol._WORKER.clear()
    assert len(passes) == row["frames"] > 60 and row["windows"] >= 5
    assert isinstance(passes[0], SegmentMiner) and all(m is passes[0] for m in passes)  # the session's miner rode along
    assert robot.behavior is Behavior.NONE and robot.base_xy == (0.0, 0.0)   # it held its position
