"""The MakeHuman rig collapsed onto the avatar's mocap bodies, and its rest pose as 133 COCO-WholeBody keypoints."""

from __future__ import annotations

import re

import numpy as np

from sg.core import skeleton as sk
from sim.avatar import AvatarGeoms, finger_bone_index
from sim.humans.makehuman import MakeHumanError, Rig

_SIDE = {"L": "l", "R": "r"}
_LIMBS = {"upperarm": "upper_arm", "lowerarm": "forearm", "upperleg": "thigh", "lowerleg": "shin",
          "foot": "foot", "toe": "foot", "wrist": "palm", "metacarpal": "palm",
          "clavicle": "shoulders", "shoulder": "shoulders"}
_TRUNK = {"spine01": "torso", "spine02": "torso", "spine03": "torso", "breast": "torso",
          "spine04": "hips", "spine05": "hips", "root": "hips", "pelvis": "hips",
          "neck01": "neck", "neck02": "neck", "neck03": "neck"}


def body_for_bone(bone: str) -> str:
    """The avatar body (AvatarGeoms.BODY_NAMES, no prefix) that carries the skin of MakeHuman bone ``bone``."""
    stem, _, side = bone.partition(".")
    base = re.sub(r"\d+$", "", stem.split("-")[0])
    finger = re.fullmatch(r"finger(\d)-(\d)", stem)
    if finger and side in _SIDE:
        digit, seg = int(finger.group(1)), int(finger.group(2))
        # COCO hand: thumb 1 CMC .. 4 tip; other digits MCP at 4*(d-1)+1. MakeHuman's segment k spans
        # COCO point base+k-1 -> base+k for the thumb (base 1) and base+k-1 -> base+k for the others.
        first = 1 if digit == 1 else 4 * (digit - 1) + 1
        return f"{_SIDE[side]}_finger{finger_bone_index(first + seg, first + seg - 1)}"
    if base in _LIMBS and side in _SIDE:
        name = _LIMBS[base]
        return name if name == "shoulders" else f"{_SIDE[side]}_{name}"
    if base in _TRUNK or stem in _TRUNK:
        return _TRUNK.get(stem, _TRUNK.get(base))
    return "head"   # the head, jaw, eyes, tongue and the facial muscles all move with the head


def collapse_weights(weights: dict[str, tuple[np.ndarray, np.ndarray]], n_vertices: int) -> np.ndarray:
    """(n_vertices, n_bodies) weights over AvatarGeoms.BODY_NAMES, summed from the MakeHuman bones and normalised."""
    names = AvatarGeoms.BODY_NAMES
    out = np.zeros((n_vertices, len(names)))
    for bone, (idx, w) in weights.items():
        np.add.at(out[:, names.index(body_for_bone(bone))], idx, w)
    total = out.sum(1, keepdims=True)
    return np.divide(out, total, out=np.zeros_like(out), where=total > 0)


def _hand_points(rig: Rig, side: str) -> np.ndarray:
    """(21,3) COCO hand points from the rig: wrist, then per digit its joints and the last bone's tail."""
    pts = [rig.head[f"wrist.{side}"]]
    for digit in range(1, 6):
        segs = [f"finger{digit}-{k}.{side}" for k in (1, 2, 3)]
        pts += [rig.head[s] for s in segs] + [rig.tail[segs[-1]]]
    return np.array(pts)


def rest_keypoints(rig: Rig, body: np.ndarray) -> np.ndarray:
    """(133,3) keypoints of the rest pose from the rig's joints and the ``body`` vertices (nose, ears, heels).

    Face points other than the nose, eyes and ears are set to the head centre (no avatar body uses them).
    """
    kp = np.zeros((sk.NUM_WHOLEBODY, 3))
    try:
        for side, off in (("L", 0), ("R", 1)):
            kp[5 + off] = rig.head[f"upperarm01.{side}"]
            kp[7 + off] = rig.head[f"lowerarm01.{side}"]
            kp[9 + off] = rig.head[f"wrist.{side}"]
            kp[11 + off] = rig.head[f"upperleg01.{side}"]
            kp[13 + off] = rig.head[f"lowerleg01.{side}"]
            kp[15 + off] = rig.head[f"foot.{side}"]
            kp[1 + off] = rig.head[f"eye.{side}"]
            kp[17 + 3 * off] = rig.tail[f"toe1-2.{side}"]
            kp[18 + 3 * off] = rig.tail[f"toe5-3.{side}"]
            kp[(sk.LEFT_HAND_OFFSET, sk.RIGHT_HAND_OFFSET)[off]:][:21] = _hand_points(rig, side)
    except KeyError as e:
        raise MakeHumanError(f"rig: bone {e.args[0]!r} missing (need the default 163-bone rig)") from None
    eye_z = 0.5 * (kp[1, 2] + kp[2, 2])
    face_band = body[(np.abs(body[:, 1]) < 0.012) & (body[:, 2] < eye_z) & (body[:, 2] > eye_z - 0.07)]
    kp[0] = face_band[np.argmax(face_band[:, 0])]              # nose tip: the foremost midline point under the eyes
    for off, sign in ((0, 1.0), (1, -1.0)):
        ear_band = body[(np.abs(body[:, 2] - (eye_z - 0.02)) < 0.02) & (body[:, 0] < kp[1, 0] - 0.05)
                        & (sign * body[:, 1] > 0)]
        kp[3 + off] = ear_band[np.argmax(sign * ear_band[:, 1])]   # ear: the outermost point at eye height
        foot = body[(sign * body[:, 1] > 0) & (body[:, 2] < body[:, 2].min() + 0.03)]
        kp[19 + 3 * off] = foot[np.argmin(foot[:, 0])]             # heel: the rearmost sole point
    kp[sk.FACE] = kp[[3, 4]].mean(0)
    return kp
