"""COCO-WholeBody 3D keypoint sequences (JSON) to participant-frame keypoints, with gap handling.

The file (schema ``coco-wholebody-3d/1``, docs/importing.md)::

    {"format": "coco-wholebody-3d/1",      # optional
     "fps": 30,                            # required, 10..240 after import
     "units": "m",                         # optional: m (default), dm, cm, mm, inch
     "up": "z",                            # optional: z (default), y, -y (camera style, y down), -z
     "frames": [{"keypoints": [[x, y, z], ... 133 ...],   # or 399 numbers flat; null = frame missing
                 "scores": [s0, ..., s132]},             # optional; score <= 0 marks a keypoint missing
                ...]}

A MediaPipe Holistic sequence (``mediapipe-holistic-world/1``) is recognised by its frames'
``pose_world_landmarks``: 33 rows of [x, y, z] or [x, y, z, visibility] in metres (MediaPipe's world
axes, y down: ``up`` defaults to ``-y``), null where no person was found. They are mapped by
``sg.perception.mediapipe_wholebody.holistic_to_wholebody`` (body, feet; small toes approximated).
Holistic's hand and face landmarks are image coordinates, so they are not read: the hands and the
face come from the templates (step 3), as the report states. For a video, use ``--video``.

A keypoint is missing where it is null or NaN or its score is <= 0. Missing runs are handled so
that nothing is invented silently (each step is listed in the report):

1. frames at the start or end where any body keypoint 0..16 (COCO-17) is missing are dropped;
2. a keypoint's missing run of at most ``max_gap_s`` inside the clip is linearly interpolated;
3. a longer run of a body keypoint (0..16) is refused; of a part (face, a hand, a foot), the
   part is replaced for the whole clip by its rigid template (face fitted to nose, eyes and ears;
   relaxed hand along the forearm; foot points on the ankle), so no part jumps between measured
   and template.

Facing, floor and origin follow ``frame``; a mirrored sequence (nose behind the ears when forward
= left x up) is reflected.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np

from sg.core import skeleton as sk
from sim.motion.importers import MotionImportError, read_input
from sim.motion.importers.frame import (MIRROR_X, SMOOTHER_PARAMS, UNIT_SCALES, UP_ROTATIONS, left_vector, resample,
                                        smooth, to_participant_frame)
from sim.motion.importers.templates import (FACE_TEMPLATE, FOOT_TEMPLATE, HAND_TEMPLATE, HEAD_PIVOT_FRACTION, body_axes,
                                            face_points, foot_local, relaxed_hand_on_forearm, unit)
from sim.motion import face

FORMAT = "coco-wholebody-3d/1"
HOLISTIC_FORMAT = "mediapipe-holistic-world/1"
BODY = tuple(range(17))                     # COCO-17: frames without all of them are trimmed at the ends
HEAD = tuple(range(0, 5))
PARTS = {"face": tuple(range(sk.FACE.start, sk.FACE.stop)),
         "left_hand": tuple(range(sk.LEFT_HAND_OFFSET, sk.LEFT_HAND_OFFSET + 21)),
         "right_hand": tuple(range(sk.RIGHT_HAND_OFFSET, sk.RIGHT_HAND_OFFSET + 21)),
         "left_foot": (17, 18, 19), "right_foot": (20, 21, 22)}
ANKLE_FRACTION = 0.039                      # ankle height / stature (sim.motion.human.Body)


def _fail(source: str, fieldname: str, message: str) -> MotionImportError:
    return MotionImportError(f"{source}: field '{fieldname}': {message}")


def _read_json(path: str | os.PathLike) -> dict:
    source = str(path)
    text = read_input(path)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MotionImportError(f"{source}: line {exc.lineno}: not valid JSON ({exc.msg})") from None
    if not isinstance(data, dict):
        raise MotionImportError(f"{source}: expected a JSON object with 'fps' and 'frames', got {type(data).__name__}")
    return data


def _frame_points(entry: object, k: int, source: str) -> tuple[np.ndarray, np.ndarray]:
    """(133, 3) points with NaN where missing, and (133,) scores, of frames[k]."""
    if entry is None:
        return np.full((133, 3), np.nan), np.zeros(133)
    if not isinstance(entry, dict):
        raise _fail(source, f"frames[{k}]", f"must be an object with 'keypoints', got {type(entry).__name__}")
    raw = entry.get("keypoints")
    if raw is None:
        return np.full((133, 3), np.nan), np.zeros(133)
    flat = isinstance(raw, list) and len(raw) == 133 * 3 and not any(isinstance(v, list) for v in raw)
    try:
        if flat:
            array = np.array([np.nan if v is None else v for v in raw], dtype=np.float64)
        else:
            array = np.array([[np.nan] * 3 if p is None else [np.nan if v is None else v for v in p] for p in raw],
                             dtype=np.float64)
    except (TypeError, ValueError):
        raise _fail(source, f"frames[{k}].keypoints", "must be 133 [x, y, z] points or 399 numbers") from None
    if array.shape == (133 * 3,):
        array = array.reshape(133, 3)
    if array.shape != (133, 3):
        raise _fail(source, f"frames[{k}].keypoints", f"must be 133 [x, y, z] points or 399 numbers, got shape {array.shape}")
    scores = entry.get("scores")
    if scores is None:
        score = np.where(np.all(np.isfinite(array), axis=1), 1.0, 0.0)
    else:
        try:
            score = np.array([0.0 if s is None else s for s in scores], dtype=np.float64)
        except (TypeError, ValueError):
            raise _fail(source, f"frames[{k}].scores", "must be 133 numbers") from None
        if score.shape != (133,):
            raise _fail(source, f"frames[{k}].scores", f"must be 133 numbers, got {score.shape[0]}")
    missing = ~np.all(np.isfinite(array), axis=1) | ~np.isfinite(score) | (score <= 0.0)
    array[missing] = np.nan
    return array, np.where(missing, 0.0, score)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index runs where ``mask`` is True."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def read_wholebody_json(path: str | os.PathLike) -> tuple[np.ndarray, float, dict]:
    """(T, 133, 3) points (NaN = missing) in file units and axes, the file's fps, and its header fields."""
    source = str(path)
    data = _read_json(path)
    frames = data.get("frames")
    holistic = isinstance(frames, list) and any(isinstance(f, dict) and "pose_world_landmarks" in f for f in frames)
    fps = data.get("fps")
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not (0 < fps <= 1000) or not math.isfinite(fps):
        raise _fail(source, "fps", f"must be a number > 0, got {fps!r}")
    if not isinstance(frames, list) or not frames:
        raise _fail(source, "frames", "missing or empty (a list of {'keypoints': [...], 'scores': [...]})")
    if holistic:
        return _holistic_points(frames, source), float(fps), {"units": "m", "up": data.get("up", "-y"),
                                                              "format": HOLISTIC_FORMAT}
    fmt = data.get("format", FORMAT)
    if fmt != FORMAT:
        raise _fail(source, "format", f"expected {FORMAT!r}, got {fmt!r}")
    points = np.stack([_frame_points(entry, k, source)[0] for k, entry in enumerate(frames)])
    return points, float(fps), {"units": data.get("units", "m"), "up": data.get("up", "z"), "format": FORMAT}


def _holistic_points(frames: list, source: str) -> np.ndarray:
    """(T, 133, 3) from MediaPipe Holistic ``pose_world_landmarks`` (metres); hands and face left missing.

    Holistic's hand and face landmarks are image coordinates, not metres in the pose's frame, so
    they cannot be placed from a JSON file alone (the video importer places them with the image):
    here the hands and face come from the templates, and the report says so.
    """
    try:
        from sg.perception.mediapipe_wholebody import holistic_to_wholebody
    except ImportError as exc:
        raise MotionImportError(f"{source}: a MediaPipe Holistic sequence needs sg.perception.mediapipe_wholebody "
                                f"({exc})") from None
    out = np.full((len(frames), sk.NUM_WHOLEBODY, 3), np.nan)
    for k, entry in enumerate(frames):
        pose = entry.get("pose_world_landmarks") if isinstance(entry, dict) else None
        if pose is None:
            continue
        try:
            array = np.array([[np.nan if v is None else v for v in row] for row in pose], dtype=np.float64)
            if array.ndim != 2 or array.shape[1] not in (3, 4):
                raise ValueError(f"got shape {array.shape}")
            keypoints, confidence = holistic_to_wholebody(array, None, None, None)
        except (TypeError, ValueError) as exc:
            raise _fail(source, f"frames[{k}].pose_world_landmarks", f"must be 33 [x, y, z(, visibility)] rows ({exc})") from None
        points = np.asarray(keypoints, np.float64)[:, :3]
        points[np.asarray(confidence) <= 0.0] = np.nan
        out[k] = points
    return out


def _interpolate(points: np.ndarray, max_gap: int) -> tuple[dict[str, list[list[int]]], dict[int, list[tuple[int, int]]]]:
    """Fill interior missing runs of <= max_gap frames in place; return them and the longer runs left."""
    filled: dict[str, list[list[int]]] = {}
    long_runs: dict[int, list[tuple[int, int]]] = {}
    n = points.shape[0]
    for k in range(sk.NUM_WHOLEBODY):
        missing = np.isnan(points[:, k, 0])
        if not missing.any():
            continue
        for a, b in _runs(missing):
            if a > 0 and b < n and b - a <= max_gap:
                w = (np.arange(a, b) - (a - 1)) / (b - (a - 1))
                points[a:b, k] = (1 - w)[:, None] * points[a - 1, k] + w[:, None] * points[b, k]
                filled.setdefault(sk.WHOLEBODY_NAMES[k], []).append([a, b - 1])
            else:
                long_runs.setdefault(k, []).append((a, b))
    return filled, long_runs


def _kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations R minimising |R src_c - dst_c| per frame (src (K, 3), dst (T, K, 3), both centred)."""
    h = np.einsum("kj,tki->tij", src, dst)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(u @ vt))
    fix = np.ones((len(d), 3))
    fix[:, 2] = d
    return (u * fix[:, None, :]) @ vt


def _fill_face(points: np.ndarray) -> None:
    """The 68 face points from the head template, fitted per frame to nose, eyes and ears (fixed scale)."""
    template = face_points(1.0)
    head = points[:, list(HEAD)]
    scale = float(np.median(np.linalg.norm(head[:, 3] - head[:, 4], axis=1)) / np.linalg.norm(template[3] - template[4]))
    src = scale * template[:5]
    src_c = src - src.mean(0)
    dst_c = head - head.mean(1, keepdims=True)
    rot = _kabsch(src_c, dst_c)
    local = scale * template[5:] - src.mean(0)
    points[:, sk.FACE] = head.mean(1, keepdims=True) + np.einsum("tij,kj->tki", rot, local)


def _fill_hand(points: np.ndarray, side: str, stature: float) -> None:
    """A relaxed hand continuing the forearm, its palm down or toward the body."""
    offset = sk.LEFT_HAND_OFFSET if side == "left" else sk.RIGHT_HAND_OFFSET
    points[:, offset:offset + 21] = relaxed_hand_on_forearm(points, side, stature, left_vector(points))


def _fill_foot(points: np.ndarray, side: str, stature: float, floor: float) -> None:
    """Big toe, small toe and heel on the ankle, the foot pointing where the body faces."""
    ankle = points[:, 15 if side == "left" else 16]
    axes = body_axes(left_vector(points))
    height = float(np.median(ankle[:, 2])) - floor
    first = 17 if side == "left" else 20
    points[:, first:first + 3] = ankle[:, None] + np.einsum("tij,kj->tki", axes, foot_local(side, stature, height))


def import_keypoints_json(path: str | os.PathLike, *, fps: float = 30.0, up: str | None = None, units: str | None = None,
                          smoothing: str = "none", max_gap_s: float = 0.25) -> tuple[np.ndarray, dict]:
    """(T, 133, 3) participant-frame keypoints at ``fps`` from a COCO-WholeBody JSON sequence, and what was done."""
    source = str(path)
    points, source_fps, header = read_wholebody_json(path)
    units = units or header["units"]
    up = up or header["up"]
    if units not in UNIT_SCALES:
        raise _fail(source, "units", f"{units!r} is not one of {', '.join(UNIT_SCALES)}")
    if up not in UP_ROTATIONS:
        raise _fail(source, "up", f"{up!r} is not one of {', '.join(UP_ROTATIONS)}")
    points = (points @ UP_ROTATIONS[up].T) * UNIT_SCALES[units]
    frames_in = points.shape[0]

    core_ok = ~np.isnan(points[:, list(BODY), 0]).any(axis=1)
    if not core_ok.any():
        raise _fail(source, "frames", "no frame has all 17 body keypoints (COCO-17: nose to ankles)")
    first, last = int(np.argmax(core_ok)), int(len(core_ok) - np.argmax(core_ok[::-1]))
    dropped = ([[0, first - 1]] if first > 0 else []) + ([[last, frames_in - 1]] if last < frames_in else [])
    points = points[first:last]
    max_gap = max(0, int(math.floor(max_gap_s * source_fps + 1e-9)))
    interpolated, long_runs = _interpolate(points, max_gap)
    interpolated = {k: [[a + first, b + first] for a, b in v] for k, v in interpolated.items()}

    def where(k: int) -> str:
        a, b = long_runs[k][0]
        return (f"keypoint {sk.WHOLEBODY_NAMES[k]} is missing for frames {a + first}..{b - 1 + first} "
                f"({(b - a) / source_fps:.2f} s > --max-gap {max_gap_s:g} s)")

    for k in BODY:
        if k in long_runs:
            raise _fail(source, f"frames[{long_runs[k][0][0] + first}].keypoints[{k}]", where(k) +
                        "; a body keypoint cannot be filled from a template")
    filled_parts = {part: where(next(k for k in idx if k in long_runs))
                    for part, idx in PARTS.items() if any(k in long_runs for k in idx)}

    mirrored = _is_mirrored(points)
    if mirrored:
        points = points @ MIRROR_X.T
    measured_feet = points[:, [k for k in range(15, 23) if not any(k in PARTS[p] for p in filled_parts)]]
    ears = 0.5 * (points[:, 3] + points[:, 4])
    ankle_floor = float(np.nanmin(points[:, [15, 16], 2]))
    ear_fraction = HEAD_PIVOT_FRACTION + face.LEFT_EAR[2] / face.REFERENCE_STATURE_M
    stature = (float(np.median(ears[:, 2])) - ankle_floor) / (ear_fraction - ANKLE_FRACTION)
    floor = float(np.nanmin(measured_feet[..., 2])) if measured_feet.shape[1] > 2 else ankle_floor - ANKLE_FRACTION * stature
    if "face" in filled_parts:
        _fill_face(points)
    for side in ("left", "right"):
        if f"{side}_hand" in filled_parts:
            _fill_hand(points, side, stature)
        if f"{side}_foot" in filled_parts:
            _fill_foot(points, side, stature, floor)

    joints, placement = to_participant_frame(points, source)
    joints = smooth(joints, smoothing, source_fps)
    joints = resample(joints, source_fps, fps)
    hands = {s: ("posed-from-wrist" if f"{s}_hand" in filled_parts else "measured") for s in ("left", "right")}
    info = {
        "source_format": header["format"], "units": units, "up": up, "mirrored_source": mirrored,
        "handedness_check": "the nose lies " + ("behind the ears: source mirrored, x reflected" if mirrored else
                                                "in front of the ears") + " when forward = left x up",
        "source_fps": source_fps, "fps": float(fps), "frames_in": frames_in, "frames_out": int(joints.shape[0]),
        "frames_dropped": dropped, "frames_interpolated": interpolated, "max_gap_s": max_gap_s,
        "missing_joints": sorted({sk.WHOLEBODY_NAMES[k] for k in long_runs}),
        "filled_parts": filled_parts, "hands": hands["left"] if hands["left"] == hands["right"] else hands,
        "face": f"template ({FACE_TEMPLATE}) fitted to nose, eyes, ears" if "face" in filled_parts else "measured",
        "hand_template": HAND_TEMPLATE, "foot_template": FOOT_TEMPLATE, "stature_m": round(stature, 3),
        "smoothing": smoothing, "smoothing_params": SMOOTHER_PARAMS.get(smoothing, {}), **placement,
    }
    return joints, info


def _is_mirrored(points: np.ndarray) -> bool:
    """Whether the nose lies behind the ear midpoint (median over frames) when forward = left x up."""
    forward = body_axes(left_vector(points))[..., 0]
    ahead = np.einsum("ti,ti->t", points[:, 0] - 0.5 * (points[:, 3] + points[:, 4]), forward)
    return bool(np.median(ahead) < 0.0)
