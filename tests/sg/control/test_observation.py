"""GreeterObservation: lookup of people and the target, and building it from a perception output."""

from types import SimpleNamespace

import numpy as np

from sg.control import GreeterObservation, PersonState, make_observation
from sg.core.types import RobotState


def _person(tid):
    return PersonState(tid, None, None, False, 2.0, np.zeros(4, np.float32), 0.0)


def test_person_and_target_lookup():
    obs = GreeterObservation(1.0, (_person(3), _person(5)), 5, RobotState(1.0))
    assert obs.person(3).track_id == 3 and obs.person(9) is None and obs.person(None) is None
    assert obs.target_person.track_id == 5
    assert GreeterObservation(1.0, (_person(3),), None, RobotState(1.0)).target_person is None
    assert GreeterObservation(1.0, (), None, RobotState(1.0)).last_action_t == float("-inf")


def test_make_observation_copies_time_people_and_target():
    out = SimpleNamespace(t=2.5, people=[_person(1)], target=1)
    obs = make_observation(out, RobotState(2.5, moving=True), last_action_t=1.0)
    assert obs.t == 2.5 and isinstance(obs.people, tuple) and [p.track_id for p in obs.people] == [1] and obs.target == 1
    assert obs.robot.moving and obs.last_action_t == 1.0
