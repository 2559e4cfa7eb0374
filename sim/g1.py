"""The Unitree G1 model: file locations, body and camera names, and the walking animation.

Our own primitive model is ``assets/g1/g1.xml`` (see its README). The official mesh model is
used only for third-person pictures, when ``MENAGERIE_ROOT`` points at a menagerie checkout.
The joint order, stand pose and behaviour arm motions are the robot's own (``sg.hardware.g1_motions``),
shared with the real G1.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from sg.core.assets import ASSETS
from sg.hardware.g1_motions import JOINT_INDEX, STAND_CTRL

G1_XML = ASSETS / "g1" / "g1.xml"

PELVIS = "pelvis"
HEAD_BODY = "torso_link"  # the head (and its D435i) is rigidly part of torso_link
CAMERAS = {"greeter": "head_cam", "factory": "head_cam_factory"}  # greeter: 2 deg up; factory: 47.6 deg down
STAND_PELVIS_Z = 0.793  # initial body height of the source model; feet just clear the floor


def gait_targets(phase: float, amplitude: float) -> np.ndarray:
    """(29,) stand targets with a walking-like leg swing (animation only: the support carries the base)."""
    q = STAND_CTRL.copy()
    s = np.sin(phase)
    q[JOINT_INDEX["left_hip_pitch_joint"]] = -0.35 * amplitude * s
    q[JOINT_INDEX["right_hip_pitch_joint"]] = 0.35 * amplitude * s
    q[JOINT_INDEX["left_knee_joint"]] = 0.5 * amplitude * max(0.0, s)
    q[JOINT_INDEX["right_knee_joint"]] = 0.5 * amplitude * max(0.0, -s)
    q[JOINT_INDEX["left_shoulder_pitch_joint"]] += 0.2 * amplitude * s
    q[JOINT_INDEX["right_shoulder_pitch_joint"]] -= 0.2 * amplitude * s
    return q


def menagerie_g1_xml() -> Path | None:
    """The official mesh model's ``g1.xml`` under ``MENAGERIE_ROOT``, or None when absent."""
    root = os.environ.get("MENAGERIE_ROOT")
    if not root:
        return None
    path = Path(root) / "unitree_g1" / "g1.xml"
    return path if path.is_file() else None
