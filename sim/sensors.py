"""Rendered perception sensors: person boxes from segmentation, whole-body keypoints from projection.

``SegmentationDetector`` implements sg's Detector and ``ProjectedPoseSensor`` sg's PoseEstimator.
Visibility of each keypoint comes from a ray cast from the camera (``mj_multiRay``): a keypoint
is occluded when the ray stops clearly before it (by the avatar's own body, a prop, another
person or the robot's arm), and out of frame when it projects outside the image or behind the
camera. The noise model stands in for RTMW-l (256x192 input, SimCC split ratio 2, COCO-WholeBody
v1 whole AP 66.0; docs/hardware.md, "RTMW whole-body pose (ONNX)"). Its per-part figures are our modelling choices (see
``PoseNoiseConfig``), sized to the crop resolution that model sees, not fitted to data.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from sg.core import skeleton as sk
from sg.core.types import Detections, Frame, PersonPose, Track
from sim.avatar import KEYPOINT_TOLERANCE

SENSING_MODES = ("rendered", "ground-truth", "pixels")  # pixels: MediaPipe on the RGB (sim.pixel_sensor)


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


@dataclass(frozen=True)
class PoseNoiseConfig:
    """Keypoint noise model standing in for RTMW-l 256x192 (pixels; per-part factors are modelling choices).

    Visible keypoints: Gaussian error with per-axis std = max(floor_px, body_rel_sigma * crop height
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
    part_conf: tuple[float, float, float, float] = (0.92, 0.85, 0.88, 0.80)
    conf_jitter: float = 0.04
    small_person_px: float = 250.0    # confidence falls below this apparent height
    small_hand_px: float = 45.0       # ... and below this hand length (wrist to middle fingertip)
    blur_px_per_frame: float = 25.0   # motion doubling the error
    occluded_sigma_mult: float = 3.0
    occluded_conf: tuple[float, float] = (0.05, 0.30)
    out_conf: tuple[float, float] = (0.0, 0.08)
    face_angle_sigma: float = 0.05    # yaw/pitch noise (normalised units)
    depth_rel_sigma: float = 0.01     # D435-like depth error: 1 % of distance per metre
    crop_input_height: int = 256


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
    face: np.ndarray        # (3,) yaw, pitch (normalised by 90 deg), 1.0 when the face is toward the camera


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
    return PersonObservation(uv, depth, in_frame, visible, height_px, distance, _face_angles(kp, cam_pos))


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
        self._prev: dict[int, tuple[float, np.ndarray]] = {}

    def reset(self, seed: int | None = None) -> None:
        """Forget motion history; reseed when given a seed."""
        self._prev.clear()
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
        if self.mode == "ground-truth":
            kp = np.concatenate([ob.uv, ob.in_frame[:, None].astype(np.float64)], axis=1)
            face = ob.face.copy()
            face[2] *= float(ob.in_frame[sk.FACE].mean() > 0.5)
            return PersonPose(track_id, kp.astype(np.float32), face.astype(np.float32), box, ob.distance)
        kp = self._noisy_keypoints(i, ob, w, h)
        cfg = self.noise
        face_conf = float(np.mean(kp[sk.FACE, 2])) * ob.face[2]
        face = np.array([ob.face[0] + self.rng.normal(0, cfg.face_angle_sigma),
                         ob.face[1] + self.rng.normal(0, cfg.face_angle_sigma), face_conf])
        face[:2] = np.clip(face[:2], -1, 1)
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
        uv = ob.uv + rng.normal(0, 1, (sk.NUM_WHOLEBODY, 2)) * sigma[:, None]
        step = max(crop_px * 1.25 / cfg.crop_input_height / 2.0, 1e-3)  # SimCC bin in image pixels
        uv = np.round(uv / step) * step
        uv = np.clip(uv, 0, [w - 1, h - 1])
        return np.concatenate([uv, np.clip(conf, 0, 1)[:, None]], axis=1)

    def _spurious(self, track: Track, size: tuple[int, int]) -> PersonPose:
        """What a whole-body estimator returns on a box with nobody in it: scattered, low-confidence points."""
        x1, y1, x2, y2 = np.asarray(track.xyxy, np.float64)
        uv = np.stack([self.rng.uniform(x1, max(x2, x1 + 1), sk.NUM_WHOLEBODY),
                       self.rng.uniform(y1, max(y2, y1 + 1), sk.NUM_WHOLEBODY)], axis=1)
        conf = self.rng.uniform(0.0, 0.15, sk.NUM_WHOLEBODY)
        kp = np.concatenate([np.clip(uv, 0, [size[0] - 1, size[1] - 1]), conf[:, None]], axis=1)
        return PersonPose(track.track_id, kp.astype(np.float32), np.array([0, 0, 0.02], np.float32),
                          np.asarray(track.xyxy, np.float32), float("nan"))
