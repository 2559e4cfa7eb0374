"""Rendered perception sensors: person boxes from segmentation, whole-body keypoints from projection.

``SegmentationDetector`` implements sg's Detector and ``ProjectedPoseSensor`` sg's PoseEstimator.
Visibility of each keypoint comes from a ray cast from the camera (``mj_multiRay``): a keypoint
is occluded when the ray stops clearly before it (by the avatar's own body, a prop, another
person or the robot's arm), and out of frame when it projects outside the image or behind the
camera. The noise model stands in for RTMW-l (256x192 input, SimCC split ratio 2, COCO-WholeBody
v1 whole AP 66.0; docs/hardware.md, "RTMW whole-body pose (ONNX)"). Its per-part figures are our modelling choices (see
``PoseNoiseConfig``), sized to the crop resolution that model sees, not fitted to data. Optionally
(``PoseNoiseConfig.from_fit``, ``WorldConfig(noise_model="fitted")``) detections, errors and confidences are drawn
instead from a fit to the pixel sensor (MediaPipe Holistic) that ``sim.calibrate`` writes (``load_fit`` reads it).
In every mode the face's yaw and pitch are computed from the reported face landmarks by the robot's own function
(``sg.hardware.face``), and each part's errors are partly common to its points, as an estimator's are.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.special import ndtr, ndtri, stdtrit

from sg.core import skeleton as sk
from sg.core.assets import ASSETS
from sg.core.types import Detections, Frame, PersonPose, Track
from sg.hardware.face import face_pose_from_keypoints
from sg.perception.mediapipe_wholebody import nan_to_frame
from sim.avatar import KEYPOINT_TOLERANCE

SENSING_MODES = ("rendered", "ground-truth", "pixels")  # pixels: MediaPipe on the RGB (sim.pixel_sensor)
NOISE_MODELS = ("modelled", "fitted")   # the rendered sensor's noise: PoseNoiseConfig's figures, or the fit file


def sensing_unavailable(mode: str) -> str | None:
    """Why ``mode`` cannot run in this install (unknown, or its optional package missing); None when it can."""
    if mode not in SENSING_MODES:
        return f"sensing must be one of {', '.join(SENSING_MODES)}, got {mode!r}"
    if mode == "pixels":
        from sg.perception.mediapipe_wholebody import import_mediapipe
        try:
            import_mediapipe()
        except ImportError as exc:
            return f"sensing 'pixels': {exc}"
    return None

_PART = np.zeros(sk.NUM_WHOLEBODY, dtype=np.int64)  # 0 body, 1 feet, 2 face, 3 hands
_PART[sk.FEET], _PART[sk.FACE], _PART[sk.LEFT_HAND], _PART[sk.RIGHT_HAND] = 1, 2, 3, 3


class SensorError(ValueError):
    """A sensor configuration is invalid."""


# --- a noise model fitted to the pixel sensor (sim.calibrate writes it; docs/sensing.md, "Fitting the rendered sensor") ---

FIT_FORMAT = "sg-sensor-fit/1"
FIT_PARTS = ("body", "feet", "face", "hands")
REFERENCE_DISTANCE = 2.5   # metres: the fitted error scale is given here (scale_log's c0)
DEFAULT_FIT_PATH = ASSETS / "sensors" / "fitted_mediapipe.json"
# A frame's five detection rows (the two hands apart), each with its slice and the part whose fit it uses.
_FIT_ROWS = ((sk.BODY, 0), (sk.FEET, 1), (sk.FACE, 2), (sk.LEFT_HAND, 3), (sk.RIGHT_HAND, 3))
_PART_SIZES = {"body": 17, "feet": 6, "face": 68, "hands": 21}
# Where a hand is held decides whether Holistic finds it: in front of the torso it is missed far more often.
_ARM_POINTS = {"left": (sk.LEFT_WRIST, sk.LEFT_SHOULDER, sk.LEFT_HIP), "right": (sk.RIGHT_WRIST, sk.RIGHT_SHOULDER,
                                                                                sk.RIGHT_HIP)}


def wrist_height(uv: np.ndarray, side: str) -> np.ndarray:
    """Image height of a wrist on its own side's torso, from (..., 133, 2) pixels: 0 at the shoulder, 1 at the hip."""
    w, s, h = _ARM_POINTS[side]
    span = uv[..., h, 1] - uv[..., s, 1]
    return (uv[..., w, 1] - uv[..., s, 1]) / np.where(np.abs(span) < 1.0, 1.0, span)


def hand_span(uv: np.ndarray, side: str) -> np.ndarray:
    """How large a hand looks, from (..., 133, 2) pixels: the diagonal of its 21 points' box over the torso's image
    length (mid-shoulder to mid-hip). On the calibration's frames it spans 0.30-0.53 (5th-95th percentile); a stop's
    open palm reads 0.49 (median), a hand busy on a phone or cup 0.33."""
    hand = uv[..., sk.LEFT_HAND if side == "left" else sk.RIGHT_HAND, :]
    diag = np.linalg.norm(hand.max(axis=-2) - hand.min(axis=-2), axis=-1)
    shoulders = 0.5 * (uv[..., sk.LEFT_SHOULDER, :] + uv[..., sk.RIGHT_SHOULDER, :])
    hips = 0.5 * (uv[..., sk.LEFT_HIP, :] + uv[..., sk.RIGHT_HIP, :])
    return diag / np.maximum(np.linalg.norm(shoulders - hips, axis=-1), 1.0)


# A part's detection chain in a frame: found, missed for this frame only (a flicker), or lost until it recovers.
FOUND, FLICKER, LOST = 0, 1, 2
NOT_STARTED = -1   # the chain's state before a person's first frame (or after a gap in their frames)


def person_rate(p, z, sigma):
    """Detection rates p moved by a person's trial-long probit offsets z ~ N(0, 1) of spread sigma (vectorised).

    The mean over z is p again, so the fitted rates hold on average; sigma 0 returns p as it is. Holistic finds
    some people's hands in every frame and loses others' for most of a clip, which no per-frame rate gives.
    """
    p, z, sigma = (np.asarray(a, np.float64) for a in (p, z, sigma))
    moved = ndtr(ndtri(np.clip(p, 1e-9, 1 - 1e-9)) * np.sqrt(1.0 + sigma ** 2) + sigma * z)
    return np.where((sigma > 0) & (p > 0) & (p < 1), moved, p)


def detection_step(p, state, u, flicker, recovery) -> np.ndarray:
    """Next states of detection chains (vectorised) from this frame's rate p, the previous state and a uniform u each.

    A miss lasts one frame with probability ``flicker``, else it is a loss that ends with probability ``recovery``
    per frame. The hazard of a miss is set so that each chain finds its part p of the time; a rate too low for
    that mean miss length shortens the losses instead. ``flicker`` 0 is the two-state chain of older fits.
    """
    p, state, u, flicker, recovery = np.broadcast_arrays(
        np.asarray(p, np.float64), np.asarray(state), np.asarray(u, np.float64),
        np.asarray(flicker, np.float64), np.asarray(recovery, np.float64))
    odds = (1.0 - p) / np.maximum(p, 1e-12)
    mean_miss = flicker + (1.0 - flicker) / np.maximum(recovery, 1e-12)
    hazard = odds / mean_miss
    low = hazard > 1.0
    back = np.where(low, (1.0 - flicker) / np.maximum(odds - flicker, 1e-12), recovery)
    hazard = np.minimum(hazard, 1.0)
    flicker_share = (1.0 - p) * flicker / np.maximum(np.where(low, odds, mean_miss), 1e-12)   # of first frames
    first = np.where(u < p, FOUND, np.where(u < p + flicker_share, FLICKER, LOST))
    after_found = np.where(u < 1.0 - hazard, FOUND, np.where(u < 1.0 - hazard + hazard * flicker, FLICKER, LOST))
    after_lost = np.where(u < back, FOUND, LOST)
    out = np.select([state == FOUND, state == FLICKER, state == LOST], [after_found, FOUND, after_lost], first)
    return np.where(p >= 1.0, FOUND, np.where(p <= 0.0, LOST, out)).astype(np.int8)


def _part_correlated(own: np.ndarray, common: np.ndarray, shared: np.ndarray) -> np.ndarray:
    """(133, 2) standard normal errors whose points share ``shared[r]`` of their variance within each row of _FIT_ROWS.

    ``own`` is (133, 2) per point, ``common`` (rows, 2) per row; each point keeps a N(0, 1) marginal per axis.
    """
    out = own.copy()
    for (sl, _), c, f in zip(_FIT_ROWS, common, shared):
        out[sl] = math.sqrt(1.0 - f) * own[sl] + math.sqrt(f) * c
    return out


def detection_rate(d, distance_m, rate, factors):
    """P(found) at distances d (rate interpolated over distance_m) times, for each (edges, factor, values) of
    ``factors``, the factor of each value's bin, capped at 1; vectorised over d and the values. A factor without
    edges or values (None), or a value that is not finite, leaves the rate as it is."""
    p = np.interp(d, distance_m, rate)
    for edges, factor, value in factors:
        if len(edges) and value is not None:
            v = np.asarray(value, np.float64)
            ok = np.isfinite(v)
            p = p * np.where(ok, np.asarray(factor)[np.searchsorted(edges, np.where(ok, v, 0.0), side="right")], 1.0)
    return np.minimum(p, 1.0)


@dataclass(frozen=True)
class PartFit:
    """One part's fitted detection, 2-D error and confidence (distances d in metres, errors in pixels)."""

    detect_distance: tuple[float, ...]  # P(found | in frame, d, and for parts other than the body: the body found),
    detect_rate: tuple[float, ...]      # binned: linear between these distances (m), constant beyond them
    detect_out_of_frame: float          # P(found) when less than half the part is in frame
    loss_hazard: float                  # P(missed | found one 30-fps frame before), as measured (reported)
    recovery: float                     # P(found | lost one 30-fps frame before): how long a loss lasts
    flicker_share: float                # share of misses that last one frame only (the rest are losses)
    person_sigma: float                 # spread of a person's trial-long probit offset of the rate (person_rate) ...
    person_shared: float                # ... and the share of its variance the two hands have in common
    height_edges: tuple[float, ...]     # hands: inner edges of wrist_height bins ... (empty: detection ignores the pose)
    height_factor: tuple[float, ...]    # ... and the factor on the distance's rate in each bin
    facing_edges: tuple[float, ...]     # hands: inner edges of bins of |facing| (rad, PersonObservation.facing) ...
    facing_factor: tuple[float, ...]    # ... and the factor in each (empty: not fitted)
    span_edges: tuple[float, ...]       # hands: inner edges of bins of hand_span (a hand seen small is missed) ...
    span_factor: tuple[float, ...]      # ... and the factor in each; the three multiply, capped at 1
    dof: float                          # each axis of the error: Student-t with this many degrees of freedom ...
    scale_log: tuple[float, float]      # ... and scale exp(c0 + c1 log(d / REFERENCE_DISTANCE)) px
    ar1: float                          # lag-one correlation at 30 fps of the error's normal scores
    shared: float                       # share of each axis' error (in normal scores) that the part's points
                                        # have in common in a frame: a hand or face is misplaced as a whole
    point_bias: tuple[tuple[float, float], ...]   # per point of the part (a hand's 21 for both hands): its mean
                                                  # offset in units of the scale (MediaPipe's joints are not COCO's)
    conf_edges: tuple[float, ...]       # inner edges (px) of the error bins ...
    conf_mean: tuple[float, ...]        # ... and the mean and spread of the confidence in each bin
    conf_std: tuple[float, ...]

    def detect_p(self, d: float, height: float | None = None, facing: float | None = None,
                 span: float | None = None) -> float:
        """Probability of finding the part in frame at distance d (for a hand: its wrist at ``height``, the torso
        turned ``facing`` rad from the camera, the hand looking ``span`` large)."""
        return float(detection_rate(d, self.detect_distance, self.detect_rate,
                                    ((self.height_edges, self.height_factor, height),
                                     (self.facing_edges, self.facing_factor, None if facing is None else abs(facing)),
                                     (self.span_edges, self.span_factor, span))))

    def scale(self, d: float) -> float:
        """Student-t scale of each axis of the error at distance d, pixels."""
        c0, c1 = self.scale_log
        return float(math.exp(c0 + c1 * math.log(max(d, 0.1) / REFERENCE_DISTANCE)))


@dataclass(frozen=True)
class SensorFit:
    """The fitted file: a ``PartFit`` per ``FIT_PARTS`` entry, the hand swap rate, and where it came from."""

    parts: tuple[PartFit, PartFit, PartFit, PartFit]
    hand_swap_rate: float               # per found hand and frame: it is reported on the other hand
    path: str


def _field(where: str, obj, key: str):
    if not isinstance(obj, dict) or key not in obj:
        raise SensorError(f"{where}: missing field {key!r}")
    return obj[key]


def _number(where: str, obj, key: str, lo: float, hi: float) -> float:
    v = _field(where, obj, key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
        raise SensorError(f"{where}: field {key!r} must be a finite number in [{lo:g}, {hi:g}], got {v!r}")
    return float(v)


def _numbers(where: str, obj, key: str, n: int | None, lo: float, hi: float) -> tuple[float, ...]:
    v = _field(where, obj, key)
    if not isinstance(v, list) or (n is not None and len(v) != n):
        raise SensorError(f"{where}: field {key!r} must be a list of {n if n is not None else 'some'} numbers, got {v!r}")
    return tuple(_number(where, {f"{key}[{k}]": x}, f"{key}[{k}]", lo, hi) for k, x in enumerate(v))


def _pairs(where: str, obj, key: str, n: int) -> tuple[tuple[float, float], ...]:
    v = _field(where, obj, key)
    if not isinstance(v, list) or len(v) != n:
        raise SensorError(f"{where}: field {key!r} must be a list of {n} [x, y] pairs, got {type(v).__name__} "
                          f"of {len(v) if isinstance(v, list) else '?'}")
    return tuple(_numbers(where, {f"{key}[{k}]": xy}, f"{key}[{k}]", 2, -100.0, 100.0) for k, xy in enumerate(v))


def _factor_bins(where: str, det: dict, name: str) -> dict:
    """An optional detection factor of a part by ``name`` (height, facing, span); older fits lack them: factor 1."""
    if f"{name}_edges" not in det and f"{name}_factor" not in det:
        return {f"{name}_edges": (), f"{name}_factor": ()}
    edges = _numbers(where, det, f"{name}_edges", None, -100.0, 100.0)
    if any(b <= a for a, b in zip(edges, edges[1:])):
        raise SensorError(f"{where}: field '{name}_edges' must increase, got {list(edges)}")
    return {f"{name}_edges": edges,
            f"{name}_factor": _numbers(where, det, f"{name}_factor", len(edges) + 1, 0.0, 100.0)}


def _miss_dynamics(where: str, det: dict) -> dict:
    """Flickers and a person's offset of the rate; older fits lack them: every miss a loss, one rate for everyone."""
    return {"flicker_share": _number(where, det, "flicker_share", 0.0, 1.0) if "flicker_share" in det else 0.0,
            "person_sigma": _number(where, det, "person_sigma", 0.0, 10.0) if "person_sigma" in det else 0.0,
            "person_shared": _number(where, det, "person_shared", 0.0, 1.0) if "person_shared" in det else 0.0}


def validate_fit(data, path: str = "<fit>") -> SensorFit:
    """A parsed fit file -> ``SensorFit``; SensorError naming the file and the field otherwise."""
    if not isinstance(data, dict) or data.get("format") != FIT_FORMAT:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise SensorError(f"{path}: field 'format' must be {FIT_FORMAT!r}, got {got!r}")
    ref = _number(path, data, "reference_distance_m", 0.0, 100.0)
    if ref != REFERENCE_DISTANCE:
        raise SensorError(f"{path}: field 'reference_distance_m' must be {REFERENCE_DISTANCE}, got {ref}")
    parts_in = _field(path, data, "parts")
    parts = []
    for name in FIT_PARTS:
        part = _field(f"{path}: parts", parts_in, name)
        where = f"{path}: parts.{name}"
        det, err, conf = (_field(where, part, k) for k in ("detection", "error", "confidence"))
        dd = _numbers(f"{where}.detection", det, "distance_m", None, 0.0, 100.0)
        if not dd or any(b <= a for a, b in zip(dd, dd[1:])):
            raise SensorError(f"{where}.detection: field 'distance_m' must be non-empty and increase, got {list(dd)}")
        edges = _numbers(f"{where}.confidence", conf, "edges_px", None, 0.0, 1e4)
        if any(b <= a for a, b in zip(edges, edges[1:])):
            raise SensorError(f"{where}.confidence: field 'edges_px' must increase, got {list(edges)}")
        k = len(edges) + 1
        parts.append(PartFit(
            detect_distance=dd,
            detect_rate=_numbers(f"{where}.detection", det, "rate", len(dd), 0.0, 1.0),
            detect_out_of_frame=_number(f"{where}.detection", det, "out_of_frame", 0.0, 1.0),
            loss_hazard=_number(f"{where}.detection", det, "loss_hazard", 0.0, 1.0),
            recovery=_number(f"{where}.detection", det, "recovery", 0.0, 1.0),
            **_miss_dynamics(f"{where}.detection", det),
            **_factor_bins(f"{where}.detection", det, "height"),
            **_factor_bins(f"{where}.detection", det, "facing"),
            **_factor_bins(f"{where}.detection", det, "span"),
            dof=_number(f"{where}.error", err, "dof", 0.5, 1000.0),
            scale_log=_numbers(f"{where}.error", err, "scale_log", 2, -20.0, 20.0),
            ar1=_number(f"{where}.error", err, "ar1", -0.999, 0.999),
            shared=_number(f"{where}.error", err, "shared", 0.0, 0.99) if "shared" in err else 0.0,   # older fits: 0
            point_bias=_pairs(f"{where}.error", err, "point_bias", _PART_SIZES[name]),
            conf_edges=edges,
            conf_mean=_numbers(f"{where}.confidence", conf, "mean", k, 0.0, 1.0),
            conf_std=_numbers(f"{where}.confidence", conf, "std", k, 0.0, 1.0)))
    swap = _number(f"{path}: hands", _field(path, data, "hands"), "swap_rate", 0.0, 1.0)
    return SensorFit(tuple(parts), swap, str(path))


def load_fit(path: str | Path = DEFAULT_FIT_PATH) -> SensorFit:
    """Read and validate a fit file (``sim.calibrate`` writes them); SensorError naming the file and field."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise SensorError(f"{path}: cannot read the sensor fit ({exc.strerror or exc}); "
                          f"`python -m sim.calibrate` writes one") from exc
    except json.JSONDecodeError as exc:
        raise SensorError(f"{path}: not JSON (line {exc.lineno}: {exc.msg})") from exc
    return validate_fit(data, str(path))


@dataclass(frozen=True)
class PoseNoiseConfig:
    """Keypoint noise model standing in for RTMW-l 256x192 (pixels; per-part factors are modelling choices).

    Visible keypoints: Gaussian error, partly common to a part's points (``part_shared``), with per-axis std = max(floor_px, body_rel_sigma * crop height
    in px * (1 + distance_growth * max(0, depth - 2 m))) * part factor * (1 + speed /
    blur_px_per_frame), the crop height being the person's apparent height capped at the image
    height. Measured medians of the 2-D error for a still person at 640x480: body 6.3 px at 2 m
    (person 567 px tall, crop 480 px) and 5.4 px at 3.5 m (317 px); hands 15.6 / 13.4 px; face 4.4 / 3.8 px. Coordinates are quantised to the SimCC bin (half a crop pixel of the 1.25x-enlarged
    box). Confidence: base per part, lowered for small people/hands and fast joints. Occluded
    keypoints keep a guess with ``occluded_sigma_mult`` times the error and a confidence in
    ``occluded_conf``; out-of-frame keypoints are clamped to the image with confidence in ``out_conf``.
    """

    body_rel_sigma: float = 0.010
    floor_px: float = 1.0
    distance_growth: float = 0.25
    part_sigma: tuple[float, float, float, float] = (1.0, 1.5, 0.7, 2.5)      # body, feet, face, hands
    # Share of each part's per-axis error variance that its points have in common in a frame (the rest is each
    # point's own). Measured on MediaPipe Holistic's estimates of mesh people (2,560 frames, all ten gestures,
    # 1.5-4 m; docs/sensing.md): body 0.26, face 0.73, hands 0.58 and 0.75. The feet take the body's. Independent
    # errors (all 0) would scatter a face's landmarks and a hand's fingers far more than an estimator does.
    part_shared: tuple[float, float, float, float] = (0.26, 0.26, 0.73, 0.65)
    part_conf: tuple[float, float, float, float] = (0.92, 0.85, 0.88, 0.80)
    conf_jitter: float = 0.04
    small_person_px: float = 250.0    # confidence falls below this apparent height
    small_hand_px: float = 45.0       # ... and below this hand length (wrist to middle fingertip)
    blur_px_per_frame: float = 25.0   # motion doubling the error
    occluded_sigma_mult: float = 3.0
    occluded_conf: tuple[float, float] = (0.05, 0.30)
    out_conf: tuple[float, float] = (0.0, 0.08)
    depth_rel_sigma: float = 0.01     # D435-like depth error: 1 % of distance per metre
    crop_input_height: int = 256
    # None: the modelled noise above. A SensorFit (``from_fit``): keypoint detection, error and confidence are
    # drawn from the fit to the pixel sensor instead; the depth and occlusion settings still apply.
    fit: SensorFit | None = None

    @classmethod
    def from_fit(cls, path: str | Path = DEFAULT_FIT_PATH, **overrides) -> "PoseNoiseConfig":
        """The noise fitted to MediaPipe Holistic by ``sim.calibrate`` (default: assets/sensors/fitted_mediapipe.json)."""
        return cls(fit=load_fit(path), **overrides)


@dataclass(frozen=True)
class DetectorConfig:
    """Person boxes from a low-resolution segmentation render."""

    min_pixels: int = 600                 # full-resolution person pixels below which the person is missed
    min_visible_keypoints: float = 0.25   # ... or when fewer body keypoints than this fraction are visible,
    large_pixels: int = 20_000            # ... unless this many pixels show: a real detector finds a person who
                                          # fills the view even when most joints are out of it (someone close)
    false_positive_rate: float = 0.0      # spurious boxes per frame
    box_jitter: float = 0.0               # box corner noise as a fraction of box size


@dataclass
class PersonObservation:
    """What the camera sees of one person at one instant (ground truth, before noise)."""

    uv: np.ndarray          # (133, 2) projected pixels
    depth: np.ndarray       # (133,) metres along the optical axis
    in_frame: np.ndarray    # (133,) bool
    visible: np.ndarray     # (133,) bool: in frame and not occluded
    height_px: float        # apparent height of the person (body keypoints, unclipped)
    distance: float         # head camera to mid-hip, horizontal, metres (see observe_person)
    face: np.ndarray        # (3,) the head's true yaw, pitch (by 90 deg), 1.0 when toward the camera; the sensors
                            # report yaw and pitch from the face landmarks and use only the toward flag
    facing: float           # rad the torso is turned from square on to the camera (0 facing it, +-pi its back)


def observe_person(world, i: int) -> PersonObservation:
    """Project person i's keypoints through the head camera and test each with a ray.

    ``distance`` is measured from the head camera, as the robot's depth camera does: the G1's
    D435 sits 0.054 m ahead of (and 0.018 m left of) the pelvis, so facing a person it reads about
    5 cm less than the pelvis-to-mid-hip distance the scorer measures (``World.person_distance``).
    An approach that stops on a camera reading of 1.1-1.15 m (``sg.core.interfaces.approach_stop_distance``
    plus G1Robot's arrive tolerance) therefore leaves the pelvis about 1.15-1.2 m from the mid-hip.
    """
    cam = world.camera
    kp = world.keypoints_3d(i)
    uv, depth = cam.project(kp)
    w, h = cam.intrinsics.width, cam.intrinsics.height
    in_frame = (depth > 0.05) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    dist, hit, _ = cam.ray_hits(kp)
    visible = in_frame & (hit >= dist - KEYPOINT_TOLERANCE)
    body_v = uv[:17, 1]
    height_px = float(body_v.max() - body_v.min()) / 0.9 if np.all(depth[:17] > 0.05) else 0.0
    cam_pos, _ = cam.pose()
    mid_hip = kp[[11, 12]].mean(0)
    distance = float(np.linalg.norm((mid_hip - cam_pos)[:2]))
    return PersonObservation(uv, depth, in_frame, visible, height_px, distance, _face_angles(kp, cam_pos),
                             torso_facing(kp, cam_pos))


def torso_facing(kp: np.ndarray, cam_pos: np.ndarray) -> float:
    """Signed angle (rad) from the torso's forward direction to the camera, horizontally; 0 when square on to it.

    Forward is up x (right shoulder - left shoulder) over the mean of the shoulder and hip lines, from
    3-D keypoints in the world frame (z up).
    """
    across = (kp[sk.RIGHT_SHOULDER] - kp[sk.LEFT_SHOULDER]) + (kp[sk.RIGHT_HIP] - kp[sk.LEFT_HIP])
    forward = np.array([-across[1], across[0]])             # z x across, horizontal
    to_cam = (cam_pos - kp[[sk.LEFT_HIP, sk.RIGHT_HIP]].mean(0))[:2]
    return float(math.atan2(forward[0] * to_cam[1] - forward[1] * to_cam[0], forward @ to_cam))


def _face_angles(kp: np.ndarray, cam_pos: np.ndarray) -> np.ndarray:
    head = kp[[3, 4]].mean(0) + np.array([0.0, 0.0, 0.02])
    left = kp[3] - kp[4]
    left /= max(np.linalg.norm(left), 1e-9)
    fwd = kp[0] - head
    fwd -= left * np.dot(fwd, left)
    fwd /= max(np.linalg.norm(fwd), 1e-9)
    up = np.cross(fwd, left)
    v = cam_pos - head
    v /= max(np.linalg.norm(v), 1e-9)
    # The convention of sg.hardware.face (docs/hardware.md, "RTMW whole-body pose", Face), and the one the shipped
    # models were trained on: yaw > 0 when the face turns toward the subject's left; pitch > 0 looking up, i.e. the
    # camera sits below the face's forward direction.
    yaw = np.arctan2(-np.dot(v, left), np.dot(v, fwd)) / (np.pi / 2)
    pitch = np.arctan2(-np.dot(v, up), np.dot(v, fwd)) / (np.pi / 2)
    toward = 1.0 if np.dot(v, fwd) > 0 else 0.0
    return np.array([np.clip(yaw, -1, 1), np.clip(pitch, -1, 1), toward], dtype=np.float64)


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,M) IoU of xyxy boxes."""
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area = lambda r: (r[:, 2] - r[:, 0]) * (r[:, 3] - r[:, 1])  # noqa: E731
    return inter / np.maximum(area(a)[:, None] + area(b)[None, :] - inter, 1e-9)


def _keypoint_box(ob: PersonObservation) -> np.ndarray:
    """Tight xyxy box of a person's in-frame keypoints (zeros when none is in frame)."""
    if not ob.in_frame.any():
        return np.zeros(4)
    uv = ob.uv[ob.in_frame]
    return np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])


def reference_boxes(world) -> np.ndarray:
    """(people, 4) where each person is in the image now: its segmentation box, else its keypoint box (ground truth)."""
    boxes = world.person_boxes()
    ref = np.zeros((len(world.people), 4))
    for i in range(len(world.people)):
        ref[i] = boxes[i][0] if i in boxes else _keypoint_box(world.observation(i))
    return ref


def match_boxes(boxes: np.ndarray, ref: np.ndarray, min_iou: float = 0.1) -> dict[int, int]:
    """Row of ``boxes`` -> row of ``ref`` it covers (one-to-one, largest total IoU, at least ``min_iou``)."""
    if len(boxes) == 0 or len(ref) == 0:
        return {}
    iou = _iou(boxes, ref)
    rows, cols = linear_sum_assignment(-iou)
    return {int(r): int(c) for r, c in zip(rows, cols) if iou[r, c] > min_iou}


class SegmentationDetector:
    """Person boxes from the head camera's segmentation image (sg Detector)."""

    def __init__(self, world, config: DetectorConfig = DetectorConfig(), mode: str = "rendered", seed: int = 0):
        if mode not in SENSING_MODES:
            raise SensorError(f"SegmentationDetector.mode: unknown mode {mode!r}; known: {', '.join(SENSING_MODES)}")
        self._world, self.config, self.mode = world, config, mode
        self.rng = np.random.default_rng(seed)

    def person_boxes(self) -> dict[int, tuple[np.ndarray, int]]:
        """Person index -> (tight xyxy box of its visible pixels, full-resolution pixel count), rendered now.

        Uncached; ``World.person_boxes`` caches it for the step.
        """
        world = self._world
        cam = world.camera
        w, h = cam.intrinsics.width, cam.intrinsics.height
        out: dict[int, tuple[np.ndarray, int]] = {}
        if self.mode == "ground-truth":
            for i in range(len(world.people)):
                ob = world.observation(i)
                if ob.in_frame[:17].sum() == 0:
                    continue
                uv = ob.uv[ob.in_frame]
                box = np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
                pad = 0.06 * max(box[3] - box[1], 1.0)
                box = np.clip(box + np.array([-pad, -pad, pad, pad]), 0, [w, h, w, h])
                out[i] = (box, int((box[2] - box[0]) * (box[3] - box[1])))
            return out
        seg = cam.segmentation()
        s = cam.seg_downscale
        owner = world.geom_owner
        person = np.where(seg >= 0, owner[np.clip(seg, 0, None)], -1)
        for i in np.unique(person[person >= 0]):
            rows, cols = np.nonzero(person == i)
            box = np.array([cols.min() * s - s, rows.min() * s - s, (cols.max() + 1) * s + s, (rows.max() + 1) * s + s],
                           dtype=np.float64)
            out[int(i)] = (np.clip(box, 0, [w, h, w, h]), int(len(rows) * s * s))
        return out

    def detect(self, frame: Frame) -> Detections:
        """Boxes of the people the camera sees well enough (plus optional false positives).

        The segmentation is rendered from the world's current state: detect a frame in the
        step it was read.
        """
        cfg = self.config
        boxes, scores = [], []
        w, h = frame.size
        for i, (box, npix) in sorted(self._world.person_boxes().items()):
            ob = self._world.observation(i)
            frac = float(ob.visible[:17].mean())
            if self.mode == "rendered" and (npix < cfg.min_pixels or (frac < cfg.min_visible_keypoints
                                                                    and npix < cfg.large_pixels)):
                continue
            if cfg.box_jitter > 0:
                size = np.array([box[2] - box[0], box[3] - box[1]] * 2)
                box = np.clip(box + self.rng.normal(0, cfg.box_jitter, 4) * size, 0, [w, h, w, h])
            boxes.append(box)
            score = 1.0 if self.mode == "ground-truth" else 0.35 + 0.6 * frac + self.rng.normal(0, 0.02)
            scores.append(float(np.clip(score, 0.05, 0.99)))
        if self.mode == "rendered" and cfg.false_positive_rate > 0 and self.rng.random() < cfg.false_positive_rate:
            bw, bh = self.rng.uniform(40, 160), self.rng.uniform(80, 320)
            x, y = self.rng.uniform(0, w - bw), self.rng.uniform(0, h - bh)
            boxes.append(np.array([x, y, x + bw, y + bh]))
            scores.append(float(self.rng.uniform(0.3, 0.55)))
        if not boxes:
            return Detections.empty()
        return Detections(np.asarray(boxes, np.float32), np.asarray(scores, np.float32))


class ProjectedPoseSensor:
    """Whole-body keypoints from the avatars' 3D keypoints, with RTMW-like noise (sg PoseEstimator)."""

    def __init__(self, world, noise: PoseNoiseConfig = PoseNoiseConfig(), mode: str = "rendered", seed: int = 0):
        if mode not in SENSING_MODES:
            raise SensorError(f"ProjectedPoseSensor.mode: unknown mode {mode!r}; known: {', '.join(SENSING_MODES)}")
        self._world, self.noise, self.mode = world, noise, mode
        self.rng = np.random.default_rng(seed)
        # Per person, the last frame's state: (t, uv) for the modelled noise; (t, normal scores, detection chains)
        # for the fitted, and each person's offsets of the detection rates, drawn once until the next reset.
        self._prev: dict[int, tuple] = {}
        self._offsets: dict[int, np.ndarray] = {}

    def reset(self, seed: int | None = None) -> None:
        """Forget motion history; reseed when given a seed."""
        self._prev.clear()
        self._offsets.clear()
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def estimate(self, frame: Frame, tracks: Sequence[Track]) -> list[PersonPose]:
        """One pose per track: the person whose box overlaps the track's most, or a low-confidence guess.

        The association uses the world's truth to make the measurement (which body lies in the
        box); only the poses leave the sensor.
        """
        if not tracks:
            return []
        tb = np.array([t.xyxy for t in tracks], dtype=np.float64).reshape(-1, 4)
        assign = match_boxes(tb, reference_boxes(self._world))
        poses = []
        for k, track in enumerate(tracks):
            if k in assign:
                poses.append(self.pose_of(assign[k], track.track_id, np.asarray(track.xyxy, np.float32)))
            else:
                poses.append(self._spurious(track, frame.size))
        return poses

    def pose_of(self, i: int, track_id: int = -1, xyxy: np.ndarray | None = None) -> PersonPose:
        """The estimated pose of person i at the world's current time."""
        world = self._world
        ob = world.observation(i)
        w, h = world.camera.intrinsics.width, world.camera.intrinsics.height
        box = _keypoint_box(ob).astype(np.float32) if xyxy is None else xyxy
        # Yaw and pitch come from the 2-D face landmarks by the robot's own function (sg.hardware.face), as on the
        # RTMW and pixel paths. The head's true angles are another quantity: a level head reads pitch -0.11 from the
        # G1's camera, its landmarks +0.10; a head bowed over a phone read -0.50 against -0.35 (MediaPipe: -0.21).
        if self.mode == "ground-truth":
            kp = np.concatenate([ob.uv, ob.in_frame[:, None].astype(np.float64)], axis=1)
            yaw, pitch, _ = face_pose_from_keypoints(kp)
            face = np.array([yaw, pitch, ob.face[2] * float(ob.in_frame[sk.FACE].mean() > 0.5)])
            return PersonPose(track_id, kp.astype(np.float32), face.astype(np.float32), box, ob.distance)
        kp = self._noisy_keypoints(i, ob, w, h) if self.noise.fit is None else self._fitted_keypoints(i, ob, w, h)
        cfg = self.noise
        yaw, pitch, _ = face_pose_from_keypoints(kp)
        face = np.array([yaw, pitch, float(np.mean(kp[sk.FACE, 2])) * ob.face[2]])
        distance = ob.distance * (1 + self.rng.normal(0, cfg.depth_rel_sigma * ob.distance))
        return PersonPose(track_id, kp.astype(np.float32), face.astype(np.float32), box, float(distance))

    def _noisy_keypoints(self, i: int, ob: PersonObservation, w: int, h: int) -> np.ndarray:
        cfg, rng = self.noise, self.rng
        t = self._world.t
        prev = self._prev.get(i)
        speed = np.zeros(sk.NUM_WHOLEBODY)
        if prev is not None and 0 < t - prev[0] < 0.2:
            speed = np.linalg.norm(ob.uv - prev[1], axis=1) * (1.0 / 30.0) / (t - prev[0])  # px per 30-fps frame
        self._prev[i] = (t, ob.uv.copy())
        mid_depth = float(np.mean(ob.depth[[11, 12]]))
        rel = cfg.body_rel_sigma * (1 + cfg.distance_growth * max(0.0, mid_depth - 2.0))
        # A top-down estimator sees the detection box, which the image edge cuts for close people.
        crop_px = min(ob.height_px, float(h))
        base = max(cfg.floor_px, rel * crop_px)
        sigma = base * np.asarray(cfg.part_sigma)[_PART] * (1 + speed / cfg.blur_px_per_frame)
        conf = np.asarray(cfg.part_conf)[_PART] * min(1.0, max(0.4, ob.height_px / cfg.small_person_px))
        for off in (sk.LEFT_HAND_OFFSET, sk.RIGHT_HAND_OFFSET):
            hand_px = float(np.linalg.norm(ob.uv[off + 12] - ob.uv[off]))
            conf[off: off + 21] *= min(1.0, max(0.35, hand_px / cfg.small_hand_px))
        conf = conf / (1 + speed / (2 * cfg.blur_px_per_frame)) + rng.normal(0, cfg.conf_jitter, sk.NUM_WHOLEBODY)
        occluded = ob.in_frame & ~ob.visible
        sigma = np.where(occluded, sigma * cfg.occluded_sigma_mult, sigma)
        conf = np.where(occluded, rng.uniform(*cfg.occluded_conf, sk.NUM_WHOLEBODY), conf)
        conf = np.where(ob.in_frame, conf, rng.uniform(*cfg.out_conf, sk.NUM_WHOLEBODY))
        uv = ob.uv + _part_correlated(rng.normal(0, 1, (sk.NUM_WHOLEBODY, 2)), rng.normal(0, 1, (len(_FIT_ROWS), 2)),
                                      np.asarray(cfg.part_shared)[[p for _, p in _FIT_ROWS]]) * sigma[:, None]
        step = max(crop_px * 1.25 / cfg.crop_input_height / 2.0, 1e-3)  # SimCC bin in image pixels
        uv = np.round(uv / step) * step
        uv = np.clip(uv, 0, [w - 1, h - 1])
        return np.concatenate([uv, np.clip(conf, 0, 1)[:, None]], axis=1)

    def _fitted_keypoints(self, i: int, ob: PersonObservation, w: int, h: int) -> np.ndarray:
        """(133, 3) keypoints with detection, error and confidence drawn from ``noise.fit`` (docs/sensing.md)."""
        cfg, fit, rng = self.noise, self.noise.fit, self.rng
        t, d = self._world.t, ob.distance
        state = self._prev.get(i)
        if state is not None and not 0 < t - state[0] < 0.2:   # a gap: the estimator starts afresh
            state = None
        u = rng.random(len(_FIT_ROWS))
        p = np.empty(len(_FIT_ROWS))
        for r, (sl, part) in enumerate(_FIT_ROWS):
            pf = fit.parts[part]
            side = ("left", "right")[r - 3] if r >= 3 else None
            height = float(wrist_height(ob.uv, side)) if side else None
            span = float(hand_span(ob.uv, side)) if side else None
            p[r] = pf.detect_p(d, height, ob.facing, span) if ob.in_frame[sl].mean() >= 0.5 else pf.detect_out_of_frame
        rows = [fit.parts[part] for _, part in _FIT_ROWS]
        sigma = np.array([pf.person_sigma for pf in rows])
        p = person_rate(p, self._person_offsets(i, rows), sigma)
        chain = detection_step(p, NOT_STARTED if state is None else state[2], u,
                               [pf.flicker_share for pf in rows], [pf.recovery for pf in rows])
        own = chain == FOUND   # each part's chain (before the body's veto below)
        found = own if own[0] else np.zeros_like(own)   # Holistic finds hands and face only on a pose it found
        rho = np.array([fit.parts[part].ar1 for _, part in _FIT_ROWS])
        eps = _part_correlated(rng.normal(0, 1, (sk.NUM_WHOLEBODY, 2)), rng.normal(0, 1, (len(_FIT_ROWS), 2)),
                               np.array([fit.parts[part].shared for _, part in _FIT_ROWS]))
        z = eps
        if state is not None:
            r_pt = np.empty(sk.NUM_WHOLEBODY)
            for (sl, _), rr in zip(_FIT_ROWS, rho):
                r_pt[sl] = rr
            z = r_pt[:, None] * state[1] + np.sqrt(1.0 - r_pt ** 2)[:, None] * eps
        self._prev[i] = (t, z, chain)
        # Each axis: the point's offset plus a Student-t with the fitted dof, times the scale at d; the t comes from
        # the AR(1) normal scores through the t quantile (a Gaussian copula), so the marginal stays exactly t.
        err = np.empty((sk.NUM_WHOLEBODY, 2))
        for sl, part in _FIT_ROWS:
            pf = fit.parts[part]
            t_draw = stdtrit(pf.dof, np.clip(ndtr(z[sl]), 1e-12, 1 - 1e-12))
            err[sl] = pf.scale(d) * (np.asarray(pf.point_bias) + t_draw)
        occluded = ob.in_frame & ~ob.visible
        err[occluded] *= cfg.occluded_sigma_mult
        base = ob.uv.copy()
        swap = rng.random(2) < fit.hand_swap_rate
        for k, (hand, other) in enumerate(((sk.LEFT_HAND, sk.RIGHT_HAND), (sk.RIGHT_HAND, sk.LEFT_HAND))):
            if swap[k] and found[3 + k]:   # the hand is reported where the other hand is
                base[hand] = ob.uv[other]
        uv = np.clip(base + err, 0, [w - 1, h - 1])
        mag = np.linalg.norm(err, axis=1)
        conf = np.zeros(sk.NUM_WHOLEBODY)
        jitter = rng.normal(0, 1, sk.NUM_WHOLEBODY)
        for sl, part in _FIT_ROWS:
            pf = fit.parts[part]
            b = np.searchsorted(np.asarray(pf.conf_edges), mag[sl])
            conf[sl] = np.asarray(pf.conf_mean)[b] + np.asarray(pf.conf_std)[b] * jitter[sl]
        conf = np.where(occluded, rng.uniform(*cfg.occluded_conf, sk.NUM_WHOLEBODY), conf)
        conf = np.where(ob.in_frame, conf, rng.uniform(*cfg.out_conf, sk.NUM_WHOLEBODY))
        conf = np.clip(conf, 0.01, 1.0)   # a found point keeps some confidence: the part counts as found
        for r, (sl, _) in enumerate(_FIT_ROWS):
            if not found[r]:
                conf[sl] = 0.0
        if not found[0]:
            return np.concatenate([uv, conf[:, None]], axis=1)
        # A part the estimator lost has no place of its own: it is reported where the pixel path puts it (a hand at
        # its wrist, the face at the nose), since the recognizer reads places whatever their confidence.
        lost = uv.copy()
        for r, (sl, _) in enumerate(_FIT_ROWS):
            if not found[r]:
                lost[sl] = np.nan
        return nan_to_frame(lost, conf, (w, h)).astype(np.float64)

    def _person_offsets(self, i: int, rows: Sequence[PartFit]) -> np.ndarray:
        """Person i's probit offsets of the detection rates, one per row of _FIT_ROWS, drawn on their first frame;
        the two hands share ``person_shared`` of theirs. Zeros, and no draw, for a fit without a person spread."""
        if i not in self._offsets:
            z = np.zeros(len(_FIT_ROWS))
            if any(pf.person_sigma > 0 for pf in rows):
                z = self.rng.normal(0, 1, len(_FIT_ROWS))
                shared = rows[3].person_shared
                z[3:5] = math.sqrt(1.0 - shared) * z[3:5] + math.sqrt(shared) * self.rng.normal()
            self._offsets[i] = z
        return self._offsets[i]

    def _spurious(self, track: Track, size: tuple[int, int]) -> PersonPose:
        """What a whole-body estimator returns on a box with nobody in it: scattered, low-confidence points."""
        x1, y1, x2, y2 = np.asarray(track.xyxy, np.float64)
        uv = np.stack([self.rng.uniform(x1, max(x2, x1 + 1), sk.NUM_WHOLEBODY),
                       self.rng.uniform(y1, max(y2, y1 + 1), sk.NUM_WHOLEBODY)], axis=1)
        conf = self.rng.uniform(0.0, 0.15, sk.NUM_WHOLEBODY)
        kp = np.concatenate([np.clip(uv, 0, [size[0] - 1, size[1] - 1]), conf[:, None]], axis=1)
        return PersonPose(track.track_id, kp.astype(np.float32), np.array([0, 0, 0.02], np.float32),
                          np.asarray(track.xyxy, np.float32), float("nan"))
