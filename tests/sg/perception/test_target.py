"""TargetSelector: confident gestures first, then face, nearness and centre; focus does not flicker."""

import numpy as np
import pytest

from sg.control import PersonState
from sg.perception.target import TargetConfig, TargetSelector, candidate_score, engaging


def _person(tid, *, label=None, face=False, distance=2.0, cx=320.0, seen=0.0):
    return PersonState(tid, None, label, face, distance, np.float32([cx - 40, 100, cx + 40, 400]), seen)


def test_nobody_in_view_means_no_target():
    assert TargetSelector().select([], 0.0) is None


def test_a_confident_gesture_beats_a_nearer_central_bystander():
    people = [_person(0, distance=1.2, face=True), _person(1, label="wave", distance=3.5, cx=550)]
    assert TargetSelector().select(people, 0.0) == 1


def test_face_gated_gestures_need_the_face_to_count():
    assert not engaging(_person(0, label="idle", face=False))
    assert engaging(_person(0, label="idle", face=True))
    assert engaging(_person(0, label="stop"))
    assert not engaging(_person(0, label="not_a_class"))


def test_nearer_and_more_central_scores_higher():
    near, far = _person(0, distance=1.5), _person(1, distance=4.0)
    assert candidate_score(near, 640) > candidate_score(far, 640)
    centre, edge = _person(0, cx=320), _person(1, cx=20)
    assert candidate_score(centre, 640) > candidate_score(edge, 640)
    assert np.isfinite(candidate_score(_person(0, distance=float("nan")), 640))


def test_a_slightly_better_challenger_does_not_steal_focus():
    sel = TargetSelector()
    assert sel.select([_person(0, distance=2.5)], 0.0) == 0
    for i in range(30):
        t = i / 30
        assert sel.select([_person(0, distance=2.5, seen=t), _person(1, distance=2.0, seen=t)], t) == 0


def test_a_much_better_challenger_takes_over_after_switch_frames():
    sel = TargetSelector(TargetConfig(switch_frames=3))
    sel.select([_person(0, seen=0.0)], 0.0)
    picks = []
    for i in range(1, 6):
        t = i / 30
        picks.append(sel.select([_person(0, seen=t), _person(1, label="come", seen=t)], t))
    assert picks == [0, 0, 1, 1, 1]


def test_an_interrupted_challenge_starts_counting_again():
    sel = TargetSelector(TargetConfig(switch_frames=3))
    sel.select([_person(0, seen=0.0)], 0.0)
    labels = ["come", "come", None, "come", "come"]
    picks = []
    for i, label in enumerate(labels, start=1):
        t = i / 30
        picks.append(sel.select([_person(0, seen=t), _person(1, label=label, seen=t)], t))
    assert picks == [0, 0, 0, 0, 0]


def test_the_target_is_held_briefly_then_released_when_it_leaves():
    sel = TargetSelector(TargetConfig(hold_s=0.5))
    sel.select([_person(0, seen=0.0, label="wave"), _person(1, seen=0.0)], 0.0)
    assert sel.target == 0
    # person 0 no longer seen: kept while within hold_s, even though person 1 is a candidate
    assert sel.select([_person(0, seen=0.0, label="wave"), _person(1, seen=0.3)], 0.3) == 0
    assert sel.select([_person(0, seen=0.0, label="wave"), _person(1, seen=0.6)], 0.6) == 1


def test_ties_go_to_the_older_track_and_selection_is_deterministic():
    people = [_person(4), _person(2)]
    assert TargetSelector().select(people, 0.0) == 2


def test_config_is_validated():
    with pytest.raises(ValueError, match="switch_frames"):
        TargetConfig(switch_frames=0)
    with pytest.raises(ValueError, match="face_weight"):
        TargetConfig(face_weight=-1)
