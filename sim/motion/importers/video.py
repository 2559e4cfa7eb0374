"""A video of one person -> ``sg-recording/1``, through MediaPipe Holistic (the ``pixels`` extra).

Per frame (``sg.perception.mediapipe_wholebody``):

- body and feet: Holistic's ``pose_world_landmarks`` (metres, origin between the hips, camera
  axes), mapped to COCO-WholeBody 0..22 (small toes approximated there);
- hands: Holistic gives hands only as image landmarks (x, y pixels, z relative to the wrist at the
  scale of x). Each hand is placed at the pose's wrist in camera axes and scaled to metres so that
  its middle-finger chain (wrist, knuckle, three phalanges: a length that curling does not change)
  is as long as the generator's hand of the person's stature (``templates.hand_local``); at the end
  every hand bone keeps MediaPipe's direction and gets the template's length (``rigid_hands``);
- face: the 68 points of the face mesh (image landmarks, z at the scale of x), scaled so the mesh's
  cheek-to-cheek span at ear height (mesh 234-454) equals the pose's ear-to-ear distance, and
  placed with the mesh nose tip on the pose nose. An approximation: it keeps the mesh's shape and
  expression but the depth of the face comes from the mesh, not from the metric pose.

Then camera axes -> z up (assumes a level camera: a pitched camera leans the person), the
participant frame of ``frame.to_participant_frame`` (facing from the hips and shoulders at frame
0, floor under the lowest foot point, origin between the ankles at frame 0), smoothing
(``frame.SMOOTHERS``) and resampling to ``fps``.

Gaps: a body missing for up to ``MAX_GAP_S`` (0.3 s) between two seen frames is interpolated;
longer gaps, and frames before the first or after the last seen one, keep the nearest seen pose
and are flagged in the report. Hands and face are carried relative to their wrist / nose the same
way; a part never seen gets the generator's template (relaxed hand along the forearm, rigid face on
the eyes) and is flagged. MediaPipe is single-person: with several people it follows one of them.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from sg.core import skeleton as sk
from sg.perception.mediapipe_wholebody import HolisticEstimator, holistic_to_wholebody
from sim.motion.importers import MotionImportError
from sim.motion.importers.assemble import estimate_stature, make_recording
from sim.motion.importers.frame import SMOOTHERS, resample, smooth, to_participant_frame
from sim.motion.importers.templates import (face_points_fitted, hand_axes, hand_local, palm_hint, unit)
from sim.motion.recording import _LIMB_BONES, FPS_RANGE, Recording

MAX_GAP_S = 0.3
MAX_LIMB_DEVIATION = 0.35   # a frame whose limb is this far off its clip median is a misdetection
_MIDDLE_CHAIN = (0, 9, 10, 11, 12)       # wrist, middle knuckle, three phalanges (hand order)
_FACE_SPAN = (234, 454)                  # face-mesh cheeks at ear height (right, left)
_MESH_NOSE_TIP = 4
# camera axes (x right, y down, z away) -> z up (x right, y away, z up): a proper rotation
_CAM_TO_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _chain_length(points: np.ndarray) -> float:
    return float(sum(np.linalg.norm(points[b] - points[a]) for a, b in zip(_MIDDLE_CHAIN, _MIDDLE_CHAIN[1:])))


def fill_gaps(values: np.ndarray, present: np.ndarray, max_gap: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(T, ...) values seen where ``present``: short inner gaps interpolated, the rest held from the nearest seen frame.

    Returns (filled, interpolated mask, held mask), or None when nothing was seen.
    """
    present = np.asarray(present, bool)
    if not present.any():
        return None
    out = np.array(values, dtype=np.float64)
    interp = np.zeros(len(present), bool)
    held = np.zeros(len(present), bool)
    seen = np.flatnonzero(present)
    t = 0
    while t < len(present):
        if present[t]:
            t += 1
            continue
        end = t
        while end < len(present) and not present[end]:
            end += 1
        before = t - 1 if t > 0 else None
        after = end if end < len(present) else None
        if before is not None and after is not None and end - t <= max_gap:
            a = (np.arange(t, end) - before) / (after - before)
            shape = (-1,) + (1,) * (out.ndim - 1)
            out[t:end] = (1 - a.reshape(shape)) * out[before] + a.reshape(shape) * out[after]
            interp[t:end] = True
        else:
            out[t:end] = out[before] if before is not None else out[seen[0]]
            held[t:end] = True
        t = end
    return out, interp, held


def _runs(mask: np.ndarray) -> list[list[int]]:
    """[start, end) frame ranges where ``mask`` is true."""
    out, t = [], 0
    while t < len(mask):
        if mask[t]:
            end = t
            while end < len(mask) and mask[end]:
                end += 1
            out.append([t, end])
            t = end
        else:
            t += 1
    return out


def read_landmarks(path: Path, estimator: HolisticEstimator | None = None):
    """Holistic on every frame of a video: (list of HolisticLandmarks, source fps, frame size)."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise MotionImportError(f"{path}: field 'video': cannot be opened as a video (OpenCV/FFmpeg could not read it)")
    fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    own = estimator is None
    est = HolisticEstimator(static=False) if own else estimator
    frames, size = [], (0, 0)
    try:
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            size = (bgr.shape[1], bgr.shape[0])
            frames.append(est.landmarks(np.ascontiguousarray(bgr[..., ::-1])))
    finally:
        cap.release()
        if own:
            est.close()
    if not frames:
        raise MotionImportError(f"{path}: field 'video': no frame could be decoded")
    return frames, fps, size


def _implausible(body: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Frames whose limbs are off the clip's median length by more than ``MAX_LIMB_DEVIATION`` (misdetections)."""
    bad = np.zeros(len(present), bool)
    if present.sum() < 3:
        return bad
    idx = np.asarray(_LIMB_BONES)
    lengths = np.linalg.norm(body[:, idx[:, 1]] - body[:, idx[:, 0]], axis=-1)
    median = np.median(lengths[present], axis=0)
    dev = np.abs(lengths / np.maximum(median, 1e-6) - 1.0).max(axis=1)
    return present & (dev > MAX_LIMB_DEVIATION)


def _hand_metric(hand_px: np.ndarray, wrist_m: np.ndarray, chain_m: float) -> np.ndarray:
    """(21, 3) image hand (px, camera axes) -> metres at the pose wrist, middle chain scaled to ``chain_m``."""
    rel = hand_px - hand_px[0]
    length = _chain_length(rel)
    scale = chain_m / length if length > 1e-6 else 0.0
    return wrist_m + scale * rel


def rigid_hands(joints: np.ndarray, stature: float) -> np.ndarray:
    """Rebuild both hands of (T, 133, 3) keypoints from the wrist out with the template's bone lengths.

    MediaPipe's hand shape drifts with the hand's size in pixels (a few pixels at 3 m); keeping each
    bone's direction and giving it the generator's length for this stature keeps every hand bone
    constant, as ``validate_recording`` requires.
    """
    local = hand_local(stature)
    lengths = [np.linalg.norm(local[j] - local[p]) if p >= 0 else 0.0 for j, p in enumerate(sk.HAND21_PARENTS)]
    out = joints.copy()
    for offset in (sk.LEFT_HAND_OFFSET, sk.RIGHT_HAND_OFFSET):
        src = joints[:, offset: offset + 21]
        dst = out[:, offset: offset + 21]
        for j, p in enumerate(sk.HAND21_PARENTS):
            if p >= 0:
                dst[:, j] = dst[:, p] + lengths[j] * unit(src[:, j] - src[:, p])
    return out


def _face_metric(face_px: np.ndarray, body_m: np.ndarray) -> np.ndarray | None:
    """(468|478, 3) face mesh (px) -> (68, 3) metres on the pose head (None when the ears coincide)."""
    span_px = np.linalg.norm(face_px[_FACE_SPAN[1]] - face_px[_FACE_SPAN[0]])
    span_m = np.linalg.norm(body_m[sk.LEFT_EAR] - body_m[sk.RIGHT_EAR])
    if span_px < 1e-6 or span_m < 1e-3:
        return None
    face68, _ = holistic_to_wholebody(None, None, None, face_px)
    pts = face68[sk.FACE].astype(np.float64)
    return body_m[sk.NOSE] + (span_m / span_px) * (pts - face_px[_MESH_NOSE_TIP])


def _template_hand(joints: np.ndarray, side: str, stature: float) -> np.ndarray:
    """(T, 21, 3) relaxed hand along each frame's forearm (participant frame)."""
    wrist, elbow = (sk.LEFT_WRIST, sk.LEFT_ELBOW) if side == "left" else (sk.RIGHT_WRIST, sk.RIGHT_ELBOW)
    along = unit(joints[:, wrist] - joints[:, elbow])
    left = joints[:, sk.LEFT_SHOULDER] - joints[:, sk.RIGHT_SHOULDER]
    axes = hand_axes(side, along, palm_hint(side, along, left))          # (T, 3, 3) columns u, v, w
    local = hand_local(stature)                                           # (21, 3)
    return joints[:, wrist][:, None, :] + np.einsum("tij,kj->tki", axes, local)


def _template_face(joints: np.ndarray) -> np.ndarray:
    """(T, 68, 3) the generator's rigid face, on each frame's eyes in a head frame from the ears and nose."""
    out = np.zeros((len(joints), 68, 3))
    for t, kp in enumerate(joints):
        origin = 0.5 * (kp[sk.LEFT_EAR] + kp[sk.RIGHT_EAR])
        left = unit(kp[sk.LEFT_EAR] - kp[sk.RIGHT_EAR])
        fwd = kp[sk.NOSE] - origin
        fwd = unit(fwd - np.dot(fwd, left) * left)
        rot = np.stack([fwd, left, np.cross(fwd, left)], axis=1)       # columns forward, left, up
        local = face_points_fitted(rot.T @ (kp[sk.LEFT_EYE] - origin), rot.T @ (kp[sk.RIGHT_EYE] - origin))
        out[t] = origin + local[5:] @ rot.T
    return out


def import_video(path, label: str, *, participant: str = "video", fps: float | None = None,
                 smoothing: str = "savgol", estimator: HolisticEstimator | None = None) -> tuple[Recording, dict]:
    """A video file of one person -> (Recording in the participant frame, import report dict).

    ``fps``: the recording's rate (None: the video's own); ``smoothing``: one of ``frame.SMOOTHERS``.
    The Recording is not validated here (``save_recording`` does); the report says whether it would pass.
    Report keys: ``frames``; ``frames_no_body`` (no usable body: none found, or ``frames_rejected`` as
    misdetections); ``body_interpolated`` / ``body_held`` (+ ``body_held_runs``, [start, end) frames);
    ``hands_missing`` {left, right} frames; ``parts`` (per hand and face: missing, interpolated, held,
    template); ``templated`` (parts never seen); ``smoothing``; ``stature_m``; ``placement``;
    ``validate_recording``.
    """
    path = Path(path)
    source = str(path)
    if smoothing not in SMOOTHERS:
        raise MotionImportError(f"{source}: field 'smoothing': unknown smoother {smoothing!r}; known: {', '.join(SMOOTHERS)}")
    if fps is not None and not (FPS_RANGE[0] <= float(fps) <= FPS_RANGE[1]):
        raise MotionImportError(f"{source}: field 'fps': {fps} outside {FPS_RANGE[0]:g}..{FPS_RANGE[1]:g}")
    if not path.is_file():
        raise MotionImportError(f"{source}: field 'video': no such file")
    frames, src_fps, size = read_landmarks(path, estimator)
    fps_note = None
    if not (FPS_RANGE[0] <= src_fps <= FPS_RANGE[1]):
        fps_note = f"the video declares {src_fps:g} fps; read as 30"
        src_fps = 30.0
    n = len(frames)
    max_gap = int(math.floor(MAX_GAP_S * src_fps + 1e-9))

    # Body (camera axes, metres, hip-centred) and the parts' offsets from their anchors.
    body = np.zeros((n, sk.NUM_WHOLEBODY, 3))
    has_body = np.zeros(n, bool)
    for t, lm in enumerate(frames):
        if lm.pose_world is not None:
            kp, _ = holistic_to_wholebody(lm.pose_world, None, None, None)
            body[t], has_body[t] = kp, True
    rejected = _implausible(body, has_body)
    has_body &= ~rejected
    filled = fill_gaps(body, has_body, max_gap)
    if filled is None:
        raise MotionImportError(f"{source}: field 'video': MediaPipe Holistic found no body in any of its {n} frames")
    body, body_interp, body_held = filled
    body[:, 23:] = 0.0
    joints = body.copy()

    # Stature for the hand scale, from a first look at the body in the participant frame.
    body_zup = body @ _CAM_TO_ZUP.T
    first, _ = to_participant_frame(body_zup, source)
    stature = float(np.clip(estimate_stature(first), 1.2, 2.1))
    chain_m = _chain_length(hand_local(stature))

    report_parts = {}
    never = []
    for name, offset, wrist in (("left_hand", sk.LEFT_HAND_OFFSET, sk.LEFT_WRIST),
                                ("right_hand", sk.RIGHT_HAND_OFFSET, sk.RIGHT_WRIST)):
        rel = np.zeros((n, 21, 3))
        seen = np.zeros(n, bool)
        for t, lm in enumerate(frames):
            hand = getattr(lm, name)
            if hand is not None and has_body[t]:
                rel[t] = _hand_metric(hand, body[t, wrist], chain_m) - body[t, wrist]
                seen[t] = True
        got = fill_gaps(rel, seen, max_gap)
        if got is None:
            never.append(name)
        else:
            rel, interp, held = got
            joints[:, offset: offset + 21] = body[:, wrist][:, None] + rel
        report_parts[name] = {"frames_missing": int((~seen).sum()),
                              "interpolated": 0 if got is None else int(got[1].sum()),
                              "held": 0 if got is None else int(got[2].sum()),
                              "template": got is None}
    rel = np.zeros((n, 68, 3))
    seen = np.zeros(n, bool)
    for t, lm in enumerate(frames):
        if lm.face is not None and has_body[t]:
            face = _face_metric(lm.face, body[t])
            if face is not None:
                rel[t], seen[t] = face - body[t, sk.NOSE], True
    got = fill_gaps(rel, seen, max_gap)
    if got is None:
        never.append("face")
    else:
        joints[:, sk.FACE] = body[:, sk.NOSE][:, None] + got[0]
    report_parts["face"] = {"frames_missing": int((~seen).sum()), "interpolated": 0 if got is None else int(got[1].sum()),
                            "held": 0 if got is None else int(got[2].sum()), "template": got is None}

    joints, placement = to_participant_frame(joints @ _CAM_TO_ZUP.T, source)
    if "left_hand" in never:
        joints[:, sk.LEFT_HAND] = _template_hand(joints, "left", stature)
    if "right_hand" in never:
        joints[:, sk.RIGHT_HAND] = _template_hand(joints, "right", stature)
    if "face" in never:
        joints[:, sk.FACE] = _template_face(joints)
    out_fps = src_fps if fps is None else float(fps)
    joints = smooth(joints, smoothing, src_fps)
    joints = rigid_hands(resample(joints, src_fps, out_fps), stature)
    meta = {"generator": "sim.motion.importers.video", "source": path.name, "importer": "mediapipe-holistic",
            "stature_m": round(stature, 3), "handedness": "unknown"}
    rec = make_recording(joints, out_fps, label, participant, meta, None, source)
    from sim.motion.importers.report import validation

    report = {
        "importer": "video (MediaPipe Holistic, model_complexity 1)",
        "frames": n, "frame_size": list(size), "source_fps": src_fps, "fps": out_fps,
        "frames_no_body": int((~has_body).sum()), "frames_rejected": int(rejected.sum()),
        "body_interpolated": int(body_interp.sum()), "body_held": int(body_held.sum()),
        "body_held_runs": _runs(body_held),
        "hands_missing": {"left": report_parts["left_hand"]["frames_missing"],
                          "right": report_parts["right_hand"]["frames_missing"]},
        "parts": report_parts,
        "templated": never,
        "max_gap_s": MAX_GAP_S,
        "smoothing": smoothing,
        "stature_m": round(stature, 3),
        "placement": placement,
        "notes": [x for x in (fps_note,) if x],
        "validate_recording": validation(rec, source),
    }
    return rec, report
