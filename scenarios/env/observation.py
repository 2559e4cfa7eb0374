"""The environment's observation: what the greeter controller sees at one decision step.

A ``gymnasium.spaces.Dict`` of float32 boxes, so ``FlattenObservation`` turns it into one vector:

| key | shape | entries |
|---|---|---|
| ``fused``, ``body``, ``hand`` | (K,) | latest fused / body-head / hand-head probabilities of the target (0 before the first window) |
| ``uncertainty`` | (4,) | u, then its terms: entropy/log K, D/(1+D), 1 - mean keypoint confidence |
| ``person`` | (7,) | visible, has prediction, face present, face EMA, distance known, distance (m, 0..20), prediction age (s, 0..10) |
| ``robot`` | (5,) | busy, moving, base speed (m/s, 0..5), distance travelled toward the person (m, 0..20), time since the last action (s, 0..60; 60 when none) |
| ``robot_behavior`` | (8,) | one-hot of the current or last ``sg.core.types.Behavior`` |
"""

from __future__ import annotations

import math

import numpy as np
from gymnasium import spaces

from sg.control import PersonState
from sg.core.types import Behavior, RobotState

BEHAVIORS: tuple[Behavior, ...] = tuple(Behavior)
MAX_DISTANCE_M = 20.0
MAX_PREDICTION_AGE_S = 10.0
MAX_SINCE_ACTION_S = 60.0
MAX_SPEED = 5.0


def observation_space(num_classes: int) -> spaces.Dict:
    """The Dict space for a recognizer with ``num_classes`` classes."""
    def box(low, high):
        return spaces.Box(np.asarray(low, np.float32), np.asarray(high, np.float32), dtype=np.float32)

    k = num_classes
    return spaces.Dict({
        "fused": box(np.zeros(k), np.ones(k)),
        "body": box(np.zeros(k), np.ones(k)),
        "hand": box(np.zeros(k), np.ones(k)),
        "uncertainty": box(np.zeros(4), np.ones(4)),
        "person": box(np.zeros(7), [1, 1, 1, 1, 1, MAX_DISTANCE_M, MAX_PREDICTION_AGE_S]),
        "robot": box(np.zeros(5), [1, 1, MAX_SPEED, MAX_DISTANCE_M, MAX_SINCE_ACTION_S]),
        "robot_behavior": box(np.zeros(len(BEHAVIORS)), np.ones(len(BEHAVIORS))),
    })


def _clip(x: float, high: float) -> float:
    return min(max(float(x), 0.0), high)


def encode(person: PersonState | None, robot: RobotState, now: float, last_action_t: float,
           num_classes: int) -> dict[str, np.ndarray]:
    """Fresh arrays (never shared between calls) for one observation."""
    k = num_classes
    fused, body, hand = np.zeros(k, np.float32), np.zeros(k, np.float32), np.zeros(k, np.float32)
    uncertainty = np.zeros(4, np.float32)
    person_vec = np.zeros(7, np.float32)
    if person is not None:
        pred = person.prediction
        distance_known = math.isfinite(person.distance)
        person_vec[:] = [
            1.0, pred is not None, person.face_present, _clip(person.face_score, 1.0),
            distance_known, _clip(person.distance, MAX_DISTANCE_M) if distance_known else 0.0,
            _clip(now - pred.t, MAX_PREDICTION_AGE_S) if pred is not None else 0.0,
        ]
        if pred is not None:
            np.clip(pred.fused, 0.0, 1.0, out=fused)
            np.clip(pred.body, 0.0, 1.0, out=body)
            np.clip(pred.hand, 0.0, 1.0, out=hand)
            uncertainty[:] = [_clip(pred.u, 1.0), *(_clip(x, 1.0) for x in pred.u_terms)]
    since = now - last_action_t
    robot_vec = np.array([
        robot.busy, robot.moving, _clip(robot.base_speed, MAX_SPEED),
        _clip(math.hypot(*robot.base_xy), MAX_DISTANCE_M),
        _clip(since, MAX_SINCE_ACTION_S) if math.isfinite(since) else MAX_SINCE_ACTION_S,
    ], np.float32)
    behavior = np.zeros(len(BEHAVIORS), np.float32)
    behavior[BEHAVIORS.index(Behavior(robot.behavior))] = 1.0
    return {"fused": fused, "body": body, "hand": hand, "uncertainty": uncertainty,
            "person": person_vec, "robot": robot_vec, "robot_behavior": behavior}
