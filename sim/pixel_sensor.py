"""``--sensing pixels``: a real whole-body estimator (MediaPipe Holistic) on the rendered head-camera RGB.

``PixelSensor`` is both sg's Detector and its PoseEstimator. No ground truth reaches the pose
path: the box comes from the estimator's own landmarks and the keypoints from the pixels. It works
on whatever the world renders (capsule avatars or the skinned mesh), since it sees only the frame.

MediaPipe Holistic is single-person: one call finds at most the most prominent person, so this
sensor reports at most one box per frame, on the whole frame. (Cropping per person would need a
real person detector; the segmentation boxes are keyed to avatar identity, so they are not used.)
The segmentation detector is kept only for ``World.person_boxes``, which the scorer reads.

Distance: from aligned depth when the frame has it, else monocular, from the torso (mid-shoulder
to mid-hip) in MediaPipe's metric world landmarks over its length in pixels, else from the box.

``measure`` gives detection rates, 2-D error and cost against distance, e.g.
``python -c "from sim.pixel_sensor import measure, format_table; print(format_table(measure([1.5, 2, 2.5, 3, 3.5], avatar='mesh')))"``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from sg.core import skeleton as sk
from sg.core.types import Detections, Frame, PersonPose, Track
from sg.hardware.cameras import distance_from_depth
from sg.hardware.face import face_pose_from_keypoints
from sg.perception.mediapipe_wholebody import HolisticEstimator, keypoint_box, nan_to_frame, wholebody_from_landmarks
from sim.sensors import DetectorConfig, SegmentationDetector, _iou

_UPPER_BODY = list(range(13))   # nose .. hips: what a head camera sees of a standing person at 1.5-3.5 m


class PixelSensorError(ValueError):
    """A pixel-sensor setting is invalid."""


@dataclass(frozen=True)
class PixelSensorConfig:
    """MediaPipe Holistic settings of the pixel sensor (``static=False``: it tracks between frames of an episode)."""

    model_complexity: int = 1              # the only one whose weights ship in the wheel
    static: bool = False
    min_detection_confidence: float = 0.5  # MediaPipe's defaults
    min_tracking_confidence: float = 0.5
    min_score: float = 0.2                 # boxes with a lower mean upper-body visibility are dropped
    min_track_iou: float = 0.1             # a track takes the pose when its box overlaps the estimator's this much

    def __post_init__(self) -> None:
        for name in ("min_detection_confidence", "min_tracking_confidence", "min_score", "min_track_iou"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise PixelSensorError(f"PixelSensorConfig.{name}: must be in [0, 1], got {v!r}")


@dataclass
class _Result:
    keypoints: np.ndarray          # (133, 3) finite x, y, conf
    box: np.ndarray | None         # (4,) or None: no person
    score: float
    distance: float
    face: np.ndarray = field(default_factory=lambda: np.zeros(3, np.float32))


def torso_distance(kp_px: np.ndarray, conf: np.ndarray, world_m: np.ndarray | None, focal_px: float,
                   min_conf: float = 0.3) -> float:
    """Metres to the person from the torso's metric length over its pixel length (NaN when unknown)."""
    if world_m is None or min(conf[[5, 6, 11, 12]]) < min_conf:
        return math.nan
    mid = lambda a, i, j: 0.5 * (a[i] + a[j])  # noqa: E731
    length_m = float(np.linalg.norm(mid(world_m, 11, 12) - mid(world_m, 23, 24)))   # pose indices
    length_px = float(np.linalg.norm(mid(kp_px, 5, 6) - mid(kp_px, 11, 12)))        # COCO indices
    if length_px < 5.0 or not (0.2 < length_m < 1.0):
        return math.nan
    return focal_px * length_m / length_px


class PixelSensor:
    """Person box and whole-body keypoints from MediaPipe Holistic on the head camera's RGB (sg Detector + PoseEstimator)."""

    def __init__(self, world, config: PixelSensorConfig = PixelSensorConfig(),
                 detector: DetectorConfig = DetectorConfig(), seed: int = 0):
        self._world, self.config = world, config
        self.rng = np.random.default_rng(seed)   # World.reset reseeds it; Holistic itself draws nothing
        # Ground truth for World.person_boxes (the scorer); never used for the robot's boxes or poses.
        self._truth = SegmentationDetector(world, detector, "rendered", seed=seed)
        self._estimator: HolisticEstimator | None = None
        self._estimator = self._make_estimator()   # fail at construction, with the install hint, when mediapipe is absent
        self._episode = 0
        self._used = False          # the graph has tracked someone since it was built
        self._key: tuple | None = None
        self._result: _Result | None = None
        self.seconds = 0.0          # MediaPipe wall time, summed over calls (``measure`` reads it)
        self.calls = 0

    def _make_estimator(self) -> HolisticEstimator:
        c = self.config
        return HolisticEstimator(c.model_complexity, c.static, c.min_detection_confidence, c.min_tracking_confidence)

    # --- what the world and the scorer need ---------------------------------------------------------------
    def person_boxes(self) -> dict[int, tuple[np.ndarray, int]]:
        """Person index -> (segmentation box, pixel count): ground truth for ``World.person_boxes`` only."""
        return self._truth.person_boxes()

    def reset(self, seed: int | None = None) -> None:
        """A new episode: forget the tracked person (a fresh Holistic graph); reseed when given a seed."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._episode += 1
        self._key, self._result = None, None
        if not self.config.static and self._estimator is not None and self._used:
            self._estimator.close()
            self._estimator, self._used = None, False   # rebuilt at first use

    def close(self) -> None:
        """Release the MediaPipe graph."""
        if self._estimator is not None:
            self._estimator.close()
            self._estimator = None

    # --- running the estimator once per frame --------------------------------------------------------------
    def _run(self, frame) -> _Result:
        key = (self._episode, float(frame.t))
        if self._key == key and self._result is not None:
            return self._result
        rgb = getattr(frame, "rgb", None)
        if rgb is None:   # sim.dataset passes a time-and-size stub: render the head camera now
            frame = self._world.camera.read()
            rgb = frame.rgb
        if self._estimator is None:
            self._estimator = self._make_estimator()
        self._used = True
        t0 = time.perf_counter()
        lm = self._estimator.landmarks(rgb)
        self.seconds += time.perf_counter() - t0
        self.calls += 1
        h, w = rgb.shape[:2]
        kp, conf = wholebody_from_landmarks(lm)
        keypoints = nan_to_frame(kp, conf, (w, h))
        box, score, distance = None, 0.0, math.nan
        if lm.pose is not None:
            score = float(np.mean(conf[_UPPER_BODY]))
            inside = np.isfinite(kp[:, 0]) & (kp[:, 0] >= 0) & (kp[:, 0] < w) & (kp[:, 1] >= 0) & (kp[:, 1] < h)
            box = keypoint_box(kp, np.where(inside, conf, 0.0))
            if box is not None:
                box = np.clip(box, 0, [w, h, w, h]).astype(np.float32)
            if box is None or score < self.config.min_score or box[2] - box[0] < 2 or box[3] - box[1] < 2:
                box = None
            else:
                depth = getattr(frame, "depth", None)
                if depth is not None:
                    distance = distance_from_depth(depth, box, keypoints)
                if math.isnan(distance):
                    distance = torso_distance(kp, conf, lm.pose_world, self._world.camera.intrinsics.focal_px)
                if math.isnan(distance):
                    distance = self._world.camera.intrinsics.distance_from_box(box)
        face = np.array(face_pose_from_keypoints(keypoints), np.float32)
        self._key, self._result = key, _Result(keypoints, box, score, float(distance), face)
        return self._result

    # --- sg's Detector and PoseEstimator -----------------------------------------------------------------
    def detect(self, frame: Frame) -> Detections:
        """At most one box: around the landmarks Holistic found in this frame, scored by their visibility."""
        r = self._run(frame)
        if r.box is None:
            return Detections.empty()
        return Detections(r.box[None].astype(np.float32), np.array([min(max(r.score, 0.05), 0.99)], np.float32))

    def estimate(self, frame: Frame, tracks: Sequence[Track]) -> list[PersonPose]:
        """One pose per track: the track that overlaps Holistic's person most gets its pose, others an empty one."""
        if not tracks:
            return []
        r = self._run(frame)
        best = -1
        if r.box is not None:
            tb = np.array([t.xyxy for t in tracks], dtype=np.float64).reshape(-1, 4)
            iou = _iou(tb, r.box[None].astype(np.float64))[:, 0]
            if iou.max() >= self.config.min_track_iou:
                best = int(np.argmax(iou))
        return [self._pose(r, t.track_id, np.asarray(t.xyxy, np.float32)) if k == best else self._empty(t, frame.size)
                for k, t in enumerate(tracks)]

    def pose_of(self, i: int, track_id: int = -1, xyxy: np.ndarray | None = None) -> PersonPose:
        """The pose Holistic finds in the head camera now (single-person: whoever is most prominent, not person i)."""
        r = self._run(_Now(self._world.t))
        box = r.box if xyxy is None else np.asarray(xyxy, np.float32)
        return self._pose(r, track_id, np.zeros(4, np.float32) if box is None else box)

    @staticmethod
    def _pose(r: _Result, track_id: int, xyxy: np.ndarray) -> PersonPose:
        kp = r.keypoints.copy()
        if r.box is None:
            kp[:, 2] = 0.0
        return PersonPose(track_id, kp, r.face.copy() if r.box is not None else np.zeros(3, np.float32),
                          xyxy.copy(), r.distance)

    @staticmethod
    def _empty(track: Track, size: tuple[int, int]) -> PersonPose:
        """Nothing found in this box: keypoints at its centre, confidence 0."""
        x1, y1, x2, y2 = np.asarray(track.xyxy, np.float64)
        kp = np.zeros((sk.NUM_WHOLEBODY, 3), np.float32)
        kp[:, 0], kp[:, 1] = np.clip((x1 + x2) / 2, 0, size[0] - 1), np.clip((y1 + y2) / 2, 0, size[1] - 1)
        return PersonPose(track.track_id, kp, np.zeros(3, np.float32), np.asarray(track.xyxy, np.float32), math.nan)


@dataclass
class _Now:
    """A frame stand-in at time t with no pixels (the sensor renders the head camera)."""

    t: float


# --- measurement ----------------------------------------------------------------------------------------------

PARTS = {"body": sk.BODY, "left_hand": sk.LEFT_HAND, "right_hand": sk.RIGHT_HAND, "face": sk.FACE}


def measure(distances: Sequence[float], participants: int = 4, gestures: Sequence[str] = ("wave", "idle"),
            frames: int = 60, avatar: str | None = None, seed: int = 0) -> dict:
    """Per distance: detection rate of body, each hand and face, median 2-D error per part vs the projected truth, cost.

    A facing person (bearing 0) from the lab pool performs each gesture; every frame is rendered
    and sensed. Error counts keypoints the estimator found (confidence > 0) that are in frame and
    not occluded in truth. Hands count as found when their 21 points are. ``rate`` is over all frames;
    ``rate_visible`` only over the frames in which at least half of the part is in frame and unoccluded in
    truth (at 1.5 m a raised hand often leaves the head camera's view, which no estimator can be blamed for).
    """
    from sim.motion.gestures import perform
    from sim.motion.participants import make_pool
    from sim.world import PersonSpec, World, WorldConfig

    kwargs = {} if avatar is None else {"avatar": avatar}
    world = World(WorldConfig(sensing="pixels", robot_dynamics=False, lidar=None, max_people=1, **kwargs), seed=seed)
    sensor: PixelSensor = world.pose_estimator
    pool = make_pool("lab", participants)
    out = {}
    try:
        for d in distances:
            found = {p: 0 for p in PARTS}
            shown = {p: 0 for p in PARTS}
            found_shown = {p: 0 for p in PARTS}
            errors = {p: [] for p in PARTS}
            dist_err, n, render_s, mp_s0, calls0 = [], 0, 0.0, sensor.seconds, sensor.calls
            for person in pool:
                for g in gestures:
                    rec = perform(person, g, 0, jitter_lead_in=False)
                    world.reset([PersonSpec(rec, distance=float(d), bearing=0.0)], seed=seed)
                    for _ in range(frames):
                        world.step()
                        t0 = time.perf_counter()
                        frame = world.camera.read()
                        render_s += time.perf_counter() - t0
                        det = sensor.detect(frame)
                        pose = sensor.pose_of(0)
                        ob = world.observation(0)
                        n += 1
                        kp = pose.keypoints
                        for part, sl in PARTS.items():
                            got = kp[sl, 2] > 0
                            if part == "body":
                                ok = len(det) > 0
                            else:
                                ok = bool(got.all())
                            found[part] += ok
                            if ob.visible[sl].mean() >= 0.5:
                                shown[part] += 1
                                found_shown[part] += ok
                            truth = ob.visible[sl] & got
                            if ok and truth.any():
                                errors[part].extend(np.linalg.norm(kp[sl, :2][truth] - ob.uv[sl][truth], axis=1).tolist())
                        if len(det) and math.isfinite(pose.distance):
                            dist_err.append(pose.distance - ob.distance)
            calls = sensor.calls - calls0
            out[f"{d:g}"] = {
                "frames": n,
                "rate": {p: round(found[p] / n, 3) for p in PARTS},
                "rate_visible": {p: (round(found_shown[p] / shown[p], 3) if shown[p] else None) for p in PARTS},
                "frames_visible": dict(shown),
                "median_error_px": {p: (round(float(np.median(e)), 2) if e else None) for p, e in errors.items()},
                "distance_error_m": {"median": round(float(np.median(dist_err)), 3) if dist_err else None,
                                     "median_abs": round(float(np.median(np.abs(dist_err))), 3) if dist_err else None},
                "mediapipe_ms": round(1000 * (sensor.seconds - mp_s0) / max(calls, 1), 1),
                "render_ms": round(1000 * render_s / n, 1),
            }
    finally:
        world.close()
    return out


def format_table(table: dict) -> str:
    """The ``measure`` result as a text table: rates, median errors (px), distance error (m), MediaPipe ms per frame."""
    def cell(v):
        return "    -" if v is None else f"{v:5.1f}"

    lines = [f"{'dist':>5} {'body':>5} {'lhand':>5} {'rhand':>5} {'face':>5} | visible: lhand rhand "
             f"| median error px: body lhand rhand  face | dist err m | MediaPipe ms | render ms"]
    vis = lambda v: "    -" if v is None else f"{v:5.2f}"  # noqa: E731
    for d, r in table.items():
        rate, e = r["rate"], r["median_error_px"]
        rv = r.get("rate_visible", {})
        lines.append(f"{d:>5} {rate['body']:5.2f} {rate['left_hand']:5.2f} {rate['right_hand']:5.2f} {rate['face']:5.2f} | "
                     f"         {vis(rv.get('left_hand'))} {vis(rv.get('right_hand'))} | "
                     f"                 {cell(e['body'])} {cell(e['left_hand'])} {cell(e['right_hand'])} {cell(e['face'])} | "
                     f"{r['distance_error_m']['median']!s:>10} | {r['mediapipe_ms']:12.1f} | {r['render_ms']:9.1f}")
    return "\n".join(lines)
