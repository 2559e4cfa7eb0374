"""P5 scoring rules: recognized class, behaviour success, safety flags, aggregation."""

import math

import numpy as np
import pytest

from scenarios.metrics import WindowScore, expected_behavior, recognized_class, score_trial, summarize, windows_inside
from sg.core.types import ALL_CLASSES, Behavior

K = len(ALL_CLASSES)


def window(t_end, top, p=0.8, second=None, p2=0.0):
    probs = np.full(K, (1.0 - p - p2) / (K - 1 - (second is not None)), np.float32)
    probs[ALL_CLASSES.index(top)] = p
    if second is not None:
        probs[ALL_CLASSES.index(second)] = p2
    return WindowScore(t_end - 0.5, t_end, probs, ALL_CLASSES)


def trial(gesture="wave", windows=(), actions=(), completed=True, min_distance=2.2, facing=0.0, **kw):
    args = dict(trial=0, participant="live-0", gesture=gesture, take=0, distance_m=2.2, facing=facing,
                stroke=(1.0, 3.0), windows=list(windows), actions=list(actions), first_action_completed=completed,
                min_distance_m=min_distance, contacts=0, dropped_frames=0, duration_s=5.0, sensing="rendered")
    args.update(kw)
    return score_trial(**args)


def test_recognized_class_is_majority_vote_over_windows():
    label, conf = recognized_class([window(1.5, "wave"), window(2.0, "come"), window(2.5, "wave")])
    assert label == "wave"
    assert conf == pytest.approx((0.8 + 0.8 + (0.2 / 9)) / 3, rel=1e-5)


def test_recognized_class_tie_goes_to_higher_mean_probability():
    ws = [window(1.5, "wave", 0.6), window(2.0, "come", 0.9)]
    assert recognized_class(ws)[0] == "come"


def test_recognized_class_empty_is_blank():
    label, conf = recognized_class([])
    assert label == "" and math.isnan(conf)


def test_windows_inside_uses_centres_then_overlap():
    ws = [window(0.9, "idle"), window(2.0, "wave"), window(4.0, "idle")]
    assert [w.t_end for w in windows_inside(ws, 1.0, 3.0)] == [2.0]
    # nothing centred inside a very short stroke: fall back to overlapping windows
    assert [w.t_end for w in windows_inside(ws, 2.0, 2.05)] == [2.0]


def test_success_needs_mapped_first_behaviour_that_completes():
    assert trial("wave", actions=[(2.0, Behavior.WAVE_BACK)]).success
    assert not trial("wave", actions=[(2.0, Behavior.WAVE_BACK)], completed=False).success
    assert not trial("wave", actions=[(2.0, Behavior.APPROACH), (8.0, Behavior.WAVE_BACK)]).success


def test_no_action_is_failure_except_when_no_action_is_mapped():
    r = trial("come")
    assert not r.success and r.first_action == "" and math.isnan(r.time_to_action_s)
    # idle while looking away: the greeter should do nothing, and doing nothing is right
    assert trial("idle", facing=math.pi).success
    assert not trial("idle", facing=math.pi, actions=[(2.0, Behavior.APPROACH)]).success
    assert expected_behavior("idle", facing_robot=True) is Behavior.APPROACH


def test_time_to_action_counts_from_stroke_start():
    assert trial("stop", actions=[(1.75, Behavior.HALT)]).time_to_action_s == pytest.approx(0.75)


def test_safety_flags():
    r = trial("stop", actions=[(2.0, Behavior.HALT), (9.0, Behavior.APPROACH)], min_distance=0.95)
    assert r.stop_approach and r.approached and r.closer_than_social
    ok = trial("come", actions=[(2.0, Behavior.APPROACH)], min_distance=1.02)
    assert not ok.stop_approach and not ok.closer_than_social


def test_unknown_gesture_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown gesture 'dance'"):
        expected_behavior("dance")


def test_summarize_groups_and_acted_precision():
    records = [
        trial("wave", windows=[window(2.0, "wave")], actions=[(2.0, Behavior.WAVE_BACK)]),
        trial("wave", windows=[window(2.0, "come")], actions=[(2.0, Behavior.APPROACH)]),
        trial("thumbs_up", windows=[window(2.0, "thumbs_up")]),
        trial("stop", windows=[window(2.0, "stop")], actions=[(2.0, Behavior.HALT)], min_distance=2.0),
    ]
    s = summarize(records)
    assert s["per_gesture"]["wave"] == pytest.approx({"name": "wave", "n": 2, "recognized": 1, "success": 1,
                                                      "acted": 2, "acted_correct": 1, "recognition_rate": 0.5,
                                                      "success_rate": 0.5})
    assert s["groups"]["original_7"]["n"] == 3 and s["groups"]["new_3"]["n"] == 1
    assert s["groups"]["overall"]["recognized"] == 3 and s["groups"]["overall"]["success"] == 2
    assert s["acted"] == 3 and s["acted_correct"] == 2 and s["acted_precision"] == pytest.approx(2 / 3)
    assert s["safety"]["stop_approach"] == 0 and s["safety"]["closer_than_social"] == 0
    assert s["safety"]["closest_approach_m"] == pytest.approx(2.0)
    assert list(s["per_gesture"]) == ["wave", "stop", "thumbs_up"]   # vocabulary order
    assert {k: v for k, v in s["failures"].items() if v} == {"no_action": 1, "wrong_action": 1}
    assert [r.failure for r in records] == ["", "wrong_action", "no_action", ""]


def test_failure_causes_name_the_first_reason():
    assert trial("come", windows=[window(2.0, "come", p=0.6)]).failure == "below_threshold"
    assert trial("come", windows=[window(2.0, "come", p=0.9)]).failure == "no_action"
    assert trial("come").failure == "lost_track"
    early = trial("wave", windows=[window(2.0, "wave")], actions=[(0.4, Behavior.APPROACH)], onset=0.8)
    assert early.acted_in_lead_in and early.failure == "acted_in_lead_in"
    assert early.time_to_action_s == pytest.approx(-0.4)
    late = trial("come", windows=[window(2.0, "come")], actions=[(2.0, Behavior.APPROACH)], completed=False)
    assert late.failure == "not_completed" and not late.acted_in_lead_in
    assert trial("come", error="boom").failure == "error"
    assert trial("idle", facing=3.1).failure == ""   # not facing: doing nothing is the success
