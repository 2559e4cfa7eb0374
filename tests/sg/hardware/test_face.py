"""Head yaw, pitch and face confidence from 2D face landmarks."""

from __future__ import annotations

import numpy as np
import pytest

from sg.core.skeleton import FACE_LEFT_EYE_OUTER, FACE_MOUTH_LEFT, FACE_MOUTH_RIGHT, FACE_NOSE_TIP, FACE_RIGHT_EYE_OUTER
from sg.hardware.face import face_pose_from_keypoints


def _face(nose_dx: float, nose_dy: float, conf: float = 0.9) -> np.ndarray:
    kp = np.zeros((133, 3), np.float32)
    kp[FACE_RIGHT_EYE_OUTER] = (90, 100, conf)   # subject's right eye at image left (facing the camera)
    kp[FACE_LEFT_EYE_OUTER] = (110, 100, conf)
    kp[FACE_MOUTH_RIGHT] = (94, 120, conf)
    kp[FACE_MOUTH_LEFT] = (106, 120, conf)
    kp[FACE_NOSE_TIP] = (100 + nose_dx, 100 + 0.55 * 20 + nose_dy, conf)
    return kp


def test_face_pose_is_zero_for_a_frontal_face_and_signed_when_turned():
    yaw, pitch, conf = face_pose_from_keypoints(_face(0, 0))
    assert abs(yaw) < 1e-6 and abs(pitch) < 1e-6 and conf == pytest.approx(0.9)
    assert face_pose_from_keypoints(_face(5, 0))[0] == pytest.approx(0.5)   # nose toward the subject's left eye
    assert face_pose_from_keypoints(_face(-30, 0))[0] == -1.0               # clipped
    assert face_pose_from_keypoints(_face(0, 5))[1] < 0                       # nose lower: looking down (up is positive)


def test_face_pose_of_an_unseen_face_is_unknown():
    assert face_pose_from_keypoints(np.zeros((133, 3), np.float32)) == (0.0, 0.0, 0.0)
