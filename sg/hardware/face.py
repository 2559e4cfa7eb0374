"""Head yaw, pitch and face confidence from 2D COCO-WholeBody face landmarks.

``sg.recognition.features`` consumes the (yaw, pitch, conf) triple but has no function that makes it
from image keypoints, so the real pose path computes it here. Yaw and pitch are ratios in
about [-1, 1], not angles: yaw is the nose tip's horizontal offset from the midpoint of the
outer eye corners in half eye-spans (positive = the subject turned to their left, which moves
the nose toward image +x when they face the camera); pitch is how far the nose tip sits above
its neutral place between the eye line and the mouth line (positive = looking up, the sign the
simulated sensor reports and the shipped models were trained on). Both are
0 for a frontal face. Confidence is the mean landmark confidence of the five points used.
The simulated pose sensor (``sim.sensors``) reports the same signs; one test builds a head and
checks both (``tests/sg/hardware/test_doctor.py``).
"""

from __future__ import annotations

import numpy as np

from sg.core.skeleton import FACE_LEFT_EYE_OUTER, FACE_MOUTH_LEFT, FACE_MOUTH_RIGHT, FACE_NOSE_TIP, FACE_RIGHT_EYE_OUTER

NEUTRAL_NOSE_RATIO = 0.55  # nose tip between eye line (0) and mouth line (1) for a level head (68-point face mean shape)
_POINTS = (FACE_RIGHT_EYE_OUTER, FACE_LEFT_EYE_OUTER, FACE_NOSE_TIP, FACE_MOUTH_RIGHT, FACE_MOUTH_LEFT)


def face_pose_from_keypoints(kp133: np.ndarray) -> tuple[float, float, float]:
    """(133, 3) pixel keypoints -> (yaw, pitch, conf); (0, 0, 0) when the face geometry is degenerate."""
    pts = np.asarray(kp133, dtype=np.float64)[list(_POINTS)]
    conf = float(np.clip(pts[:, 2], 0.0, 1.0).mean())
    eye_r, eye_l, nose, mouth_r, mouth_l = pts[:, :2]
    eye_mid = 0.5 * (eye_r + eye_l)
    mouth_mid = 0.5 * (mouth_r + mouth_l)
    half_span = 0.5 * float(np.linalg.norm(eye_l - eye_r))
    eye_to_mouth = float(np.linalg.norm(mouth_mid - eye_mid))
    if half_span < 1.0 or eye_to_mouth < 1.0:  # under a pixel: a collapsed or unseen face
        return 0.0, 0.0, 0.0
    across = (eye_l - eye_r) / (2.0 * half_span)        # unit vector, subject's right eye -> left eye
    down = (mouth_mid - eye_mid) / eye_to_mouth         # unit vector, eyes -> mouth
    rel = nose - eye_mid
    yaw = float(np.clip(np.dot(rel, across) / half_span, -1.0, 1.0))
    ratio = float(np.dot(rel, down) / eye_to_mouth)
    pitch = float(np.clip((NEUTRAL_NOSE_RATIO - ratio) / NEUTRAL_NOSE_RATIO, -1.0, 1.0))
    return yaw, pitch, conf
