"""What a motion-capture rig without finger markers records: hands replaced by the rigid relaxed template.

Most recorded human motion has no finger chains (CMU-style and Mixamo rigs, body-only keypoint
trackers). ``sim.motion import`` then carries the relaxed hand template rigidly on the wrist
(``sim.motion.importers.templates``), so an imported person's hands say nothing about the gesture.
A recognizer that has only seen the generator's articulated hands meets such hands for the first
time on real people. ``fingerless`` gives a generated recording the same hands, for training and
for evaluation, with exactly the importers' template:

- ``forearm``: the template continues the forearm, palm down or toward the body, as the keypoint
  importer fills a hand a file lacks (and a rig without a hand joint);
- ``hand-frame``: the template is carried by the hand's own orientation (wrist to middle knuckle
  and the palm's normal), as a BVH rig with a hand joint but no fingers records it.

``mixed`` (datasets only) draws one of measured / forearm / hand-frame per take from its seed.

``tracker_jitter`` adds what a markerless skeleton tracker (a Kinect-like depth skeleton) adds to
the motion it records: each arm segment and the head turn by small rotations that wander from
frame to frame, so the wrists move by a few centimetres while the bones keep their lengths.
Recorded files carry it before the robot's own sensor adds its noise.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from sg.core import skeleton as sk
from sim.motion.importers.assemble import estimate_stature
from sim.motion.importers.frame import left_vector
from sim.motion.importers.templates import HAND_TEMPLATE, hand_axes, hand_local, relaxed_hand_on_forearm, unit
from sim.motion.recording import Recording

HAND_SOURCES = ("measured", "forearm", "hand-frame", "mixed")
# How often ``mixed`` picks each: half the takes keep their hands, so the finger cues stay learnable.
MIXED_WEIGHTS = {"measured": 0.5, "forearm": 0.25, "hand-frame": 0.25}

# COCO-WholeBody hand-21 indices: wrist, index / middle / little-finger knuckles.
_WRIST, _INDEX_MCP, _MIDDLE_MCP, _PINKY_MCP = 0, 5, 9, 17


def _hand_frame_template(points: np.ndarray, side: str, stature: float) -> np.ndarray:
    """(T, 21, 3) relaxed template carried by each frame's own hand orientation."""
    offset = sk.LEFT_HAND_OFFSET if side == "left" else sk.RIGHT_HAND_OFFSET
    hand = points[:, offset:offset + 21]
    wrist = points[:, sk.LEFT_WRIST if side == "left" else sk.RIGHT_WRIST]
    along = unit(hand[:, _MIDDLE_MCP] - hand[:, _WRIST])
    thumb = unit(hand[:, _INDEX_MCP] - hand[:, _PINKY_MCP])
    # hand_axes' columns are (along, thumb side, palm normal) with thumb = along x normal (right), normal x along (left)
    normal = np.cross(thumb, along) if side == "right" else np.cross(along, thumb)
    rot = hand_axes(side, along, normal)
    return wrist[:, None] + np.einsum("tij,kj->tki", rot, hand_local(stature))


def pick_hands(how: str, seed: int) -> str:
    """The hand source of one take: ``how`` itself, or for ``mixed`` one drawn from the take's seed."""
    if how not in HAND_SOURCES:
        raise ValueError(f"hands: unknown source {how!r}; known: {', '.join(HAND_SOURCES)}")
    if how != "mixed":
        return how
    names = tuple(MIXED_WEIGHTS)
    weights = np.array([MIXED_WEIGHTS[n] for n in names])
    return names[int(np.random.default_rng([seed, 3]).choice(len(names), p=weights / weights.sum()))]


def fingerless(rec: Recording, how: str) -> Recording:
    """``rec`` with both hands replaced by the relaxed template (``forearm`` or ``hand-frame``); ``measured``: as is."""
    if how == "measured":
        return rec
    if how not in ("forearm", "hand-frame"):
        raise ValueError(f"hands: {how!r} is not one of measured, forearm, hand-frame")
    points = np.asarray(rec.joints, np.float64).copy()
    stature = float(rec.meta.get("stature_m") or estimate_stature(points))
    left = left_vector(points)
    for side, offset in (("left", sk.LEFT_HAND_OFFSET), ("right", sk.RIGHT_HAND_OFFSET)):
        if how == "forearm":
            template = relaxed_hand_on_forearm(points, side, stature, left)
        else:
            template = _hand_frame_template(points, side, stature)
        points[:, offset:offset + 21] = template
    meta = dict(rec.meta, hands=f"posed from the wrist ({how}): {HAND_TEMPLATE}")
    return replace(rec, joints=points.astype(np.float32), meta=meta)


TRACKER_AR1 = 0.8   # lag-one correlation at 30 fps of a tracker's angle errors (it smooths, so errors persist)
_ARMS = ((sk.LEFT_SHOULDER, sk.LEFT_ELBOW, sk.LEFT_WRIST, sk.LEFT_HAND),
         (sk.RIGHT_SHOULDER, sk.RIGHT_ELBOW, sk.RIGHT_WRIST, sk.RIGHT_HAND))
_HEAD = np.r_[0:5, sk.FACE]   # nose, eyes, ears and the 68 face points


def _wandering_rotations(rng: np.random.Generator, n: int, sigma_rad: float, rho: float) -> np.ndarray:
    """(n, 3, 3) rotations whose rotation vectors are AR(1) N(0, sigma_rad^2) per axis, correlated rho frame to frame."""
    from scipy.spatial.transform import Rotation

    own = rng.normal(0.0, sigma_rad, (n, 3))
    vec = np.empty_like(own)
    vec[0] = own[0]
    for k in range(1, n):
        vec[k] = rho * vec[k - 1] + np.sqrt(1.0 - rho ** 2) * own[k]
    return Rotation.from_rotvec(vec).as_matrix()


def tracker_jitter(rec: Recording, sigma_deg: float, seed: int) -> Recording:
    """``rec`` as a skeleton tracker records it: each arm's upper arm, forearm and hand, and the head, turned by
    small wandering rotations (AR(1), ``sigma_deg`` per axis, TRACKER_AR1 at 30 fps) about their proximal joint.
    Bones keep their lengths, so the recording stays valid; ``sigma_deg`` 0 returns ``rec``."""
    if sigma_deg < 0:
        raise ValueError(f"jitter: sigma_deg must be >= 0, got {sigma_deg}")
    if sigma_deg == 0:
        return rec
    rng = np.random.default_rng([seed, 29])
    points = np.asarray(rec.joints, np.float64).copy()
    n = points.shape[0]
    rho = TRACKER_AR1 ** (30.0 / float(rec.fps))
    sigma = np.radians(sigma_deg)
    for shoulder, elbow, wrist, hand in _ARMS:
        r_upper, r_fore, r_hand = (_wandering_rotations(rng, n, sigma, rho) for _ in range(3))
        r_fore = r_upper @ r_fore
        r_hand = r_fore @ r_hand
        s, e, w, h = points[:, shoulder], points[:, elbow], points[:, wrist], points[:, hand]
        e_new = s + np.einsum("tij,tj->ti", r_upper, e - s)
        w_new = e_new + np.einsum("tij,tj->ti", r_fore, w - e)
        points[:, hand] = w_new[:, None] + np.einsum("tij,tkj->tki", r_hand, h - w[:, None])
        points[:, elbow], points[:, wrist] = e_new, w_new
    neck = 0.5 * (points[:, sk.LEFT_SHOULDER] + points[:, sk.RIGHT_SHOULDER])
    r_head = _wandering_rotations(rng, n, sigma, rho)
    points[:, _HEAD] = neck[:, None] + np.einsum("tij,tkj->tki", r_head, points[:, _HEAD] - neck[:, None])
    meta = dict(rec.meta, tracker_jitter={"sigma_deg": sigma_deg, "ar1_30fps": TRACKER_AR1})
    return replace(rec, joints=points.astype(np.float32), meta=meta)
