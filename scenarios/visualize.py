"""What a trial looked like: a rerun recording (``--rerun``) and a robot-camera video (``--video``).

Both are trial observers (``scenarios.trial.TrialObserver``). The rerun layout:

- ``robot/head_cam/rgb``: the camera image (JPEG), with ``.../boxes`` (track ids) and
  ``.../pose/track_<id>`` (2D whole-body skeletons, edges from one static AnnotationContext);
- ``predictions/track_<id>/<class>`` and ``.../u``: fused class probabilities and the uncertainty
  score as time series; ``events/behavior``: executed commands and the trial's outcome;
- ``world/person_<i>/joints``: 3D skeletons; ``world/robot``: the robot base pose and its path.

Timelines: ``trial`` (index), ``frame`` (global, trials one after another) and ``sim_time``.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np

from sg.core.skeleton import HAND21_PARENTS, LEFT_HAND_OFFSET, RIGHT_HAND_OFFSET, WHOLEBODY_NAMES
from sg.core.types import Frame

APPLICATION_ID = "sociogesture_greeter"
PERSON_CLASS_ID = 1
FRAME_STRIDE = 100_000       # global frame index = trial * FRAME_STRIDE + frame in trial
MIN_KEYPOINT_CONF = 0.3      # keypoints below this are not drawn (as the recognizer barely trusts them)

# COCO-17 limbs plus both hand trees, in 133-keypoint indices.
_BODY_EDGES = [(15, 13), (13, 11), (16, 14), (14, 12), (11, 12), (5, 11), (6, 12), (5, 6), (5, 7), (6, 8),
               (7, 9), (8, 10), (1, 2), (0, 1), (0, 2), (1, 3), (2, 4), (3, 5), (4, 6)]
_HAND_EDGES = [(off + j, off + p) for off in (LEFT_HAND_OFFSET, RIGHT_HAND_OFFSET)
               for j, p in enumerate(HAND21_PARENTS) if p >= 0]
SKELETON_EDGES: list[tuple[int, int]] = _BODY_EDGES + [(9, LEFT_HAND_OFFSET), (10, RIGHT_HAND_OFFSET)] + _HAND_EDGES
_DRAWN = sorted({i for e in SKELETON_EDGES for i in e})   # face points are not drawn

_COLORS = [(230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180),
           (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212)]


def track_color(track_id: int) -> tuple[int, int, int]:
    """A stable RGB colour per track id."""
    return _COLORS[int(track_id) % len(_COLORS)]


class RerunTrialLogger:
    """Logs one trial into its own .rrd file (merged into the run's recording afterwards)."""

    def __init__(self, path: Path | str, classes: Sequence[str], recording_id: str = "greeter"):
        import rerun as rr

        self._rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.classes = tuple(classes)
        self.recording_id = recording_id
        self._rec = None
        self._k = 0
        self._trial = 0
        self._t0 = 0.0
        self._path_xy: list[list[float]] = []
        self._tracks_styled: set[int] = set()

    def begin_trial(self, spec, world) -> None:
        """Open the file sink and log the static skeleton description."""
        rr = self._rr
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=self.recording_id)
        rec.set_log_time_enabled(False)
        rec.set_log_tick_enabled(False)
        self._tmp = self.path.with_name(f".{self.path.name}.part")
        rec.save(str(self._tmp))
        rec.log("/", rr.AnnotationContext([rr.ClassDescription(
            info=rr.AnnotationInfo(id=PERSON_CLASS_ID, label="person", color=(0, 255, 0)),
            keypoint_annotations=[rr.AnnotationInfo(id=i, label=WHOLEBODY_NAMES[i]) for i in _DRAWN],
            keypoint_connections=SKELETON_EDGES)]), static=True)
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log("world/robot/heading", rr.Arrows3D(vectors=[[0.5, 0.0, 0.0]], origins=[[0.0, 0.0, 0.0]],
                                                    colors=[[0, 0, 255]]), static=True)
        self._rec, self._k, self._trial = rec, 0, int(spec.index)
        self._t0 = float(world.t)
        self._path_xy = []
        self._tracks_styled = set()
        rec.set_time("trial", sequence=self._trial)
        rec.log("events/behavior", rr.TextLog(
            f"trial {spec.index}: {spec.participant} performs {spec.gesture} (take {spec.take})",
            level=rr.TextLogLevel.INFO))

    def on_frame(self, world, frame: Frame | None, output, command) -> None:
        """Log the camera, perception, predictions, command and world state of one frame."""
        rr, rec = self._rr, self._rec
        rec.set_time("trial", sequence=self._trial)
        rec.set_time("frame", sequence=self._trial * FRAME_STRIDE + self._k)
        rec.set_time("sim_time", duration=float(world.t) - self._t0)
        self._k += 1
        if frame is not None:
            rec.log("robot/head_cam/rgb", rr.Image(frame.rgb).compress(jpeg_quality=75))
        else:
            rec.log("events/behavior", rr.TextLog("camera frame dropped", level=rr.TextLogLevel.WARN))
        if output is not None:
            self._log_perception(output)
        if command is not None:
            rec.log("events/behavior", rr.TextLog(
                f"{command.behavior.value} -> track {command.track_id} ({command.reason})", level=rr.TextLogLevel.INFO))
        for i in range(len(world.people)):
            joints = np.asarray(world.keypoints_3d(i), dtype=np.float32)
            rec.log(f"world/person_{i}/joints", rr.Points3D(joints[_DRAWN], class_ids=PERSON_CLASS_ID,
                                                            keypoint_ids=_DRAWN, radii=0.015))
        state = world.robot.state()
        x, y = state.base_xy
        rec.log("world/robot", rr.Transform3D(translation=[x, y, 0.0],
                                              rotation=rr.RotationAxisAngle(axis=[0, 0, 1], radians=state.base_yaw)))
        self._path_xy.append([x, y, 0.0])
        rec.log("world/robot_path", rr.LineStrips3D([self._path_xy], colors=[[0, 0, 255]]))

    def _log_perception(self, output) -> None:
        rr, rec = self._rr, self._rec
        tracks = list(output.tracks)
        rec.log("robot/head_cam/rgb/boxes", rr.Boxes2D(
            array=np.array([t.xyxy for t in tracks], np.float32).reshape(-1, 4), array_format=rr.Box2DFormat.XYXY,
            labels=[f"id {t.track_id}" + (" (target)" if t.track_id == output.target else "") for t in tracks],
            colors=[track_color(t.track_id) for t in tracks]))
        for pose in output.poses:
            kp = np.asarray(pose.keypoints, np.float32)
            ids = [i for i in _DRAWN if kp[i, 2] >= MIN_KEYPOINT_CONF]
            rec.log(f"robot/head_cam/rgb/pose/track_{pose.track_id}", rr.Points2D(
                kp[ids, :2].reshape(-1, 2), class_ids=PERSON_CLASS_ID, keypoint_ids=ids, radii=1.5,
                colors=[track_color(pose.track_id)]))
        for p in output.predictions:
            base = f"predictions/track_{p.track_id}"
            if p.track_id not in self._tracks_styled:
                for k, name in enumerate(p.classes):
                    rec.log(f"{base}/{name}", rr.SeriesLines(names=name, colors=[_COLORS[k % len(_COLORS)]]), static=True)
                rec.log(f"{base}/u", rr.SeriesLines(names="u", colors=[[0, 0, 0]], widths=[2.0]), static=True)
                self._tracks_styled.add(p.track_id)
            for k, name in enumerate(p.classes):
                rec.log(f"{base}/{name}", rr.Scalars(float(p.fused[k])))
            rec.log(f"{base}/u", rr.Scalars(float(p.u)))

    def end_trial(self, record) -> None:
        """Log the outcome, close the sink and move the file into place."""
        rr, rec = self._rr, self._rec
        rec.log("events/behavior", rr.TextLog(
            f"trial {record.trial} done: recognized {record.recognized or '-'}, first action "
            f"{record.first_action or 'none'}, success {record.success}, min distance {record.min_distance_m:.2f} m",
            level=rr.TextLogLevel.INFO))
        rec.flush()
        rec.disconnect()
        os.replace(self._tmp, self.path)
        self._rec = None


def merge_rrd(parts: Sequence[Path], out: Path | str, recording_id: str = "greeter") -> None:
    """Merge per-trial .rrd files into one recording, written atomically."""
    from rerun.chunk import LazyChunkStream, RrdReader

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    streams = [RrdReader(str(p)).stream() for p in parts]
    merged = streams[0] if len(streams) == 1 else LazyChunkStream.merge(*streams)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".rrd", dir=out.parent)
    os.close(fd)
    try:
        merged.write_rrd(tmp, application_id=APPLICATION_ID, recording_id=recording_id)
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def draw_overlays(rgb: np.ndarray, output, command_text: str = "") -> np.ndarray:
    """A BGR copy of the frame with boxes, track ids, skeletons, top class and the last command."""
    import cv2

    img = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    if output is not None:
        latest = {p.track_id: p for p in output.people if p.prediction is not None}
        for t in output.tracks:
            r, g, b = track_color(t.track_id)
            x0, y0, x1, y1 = (int(round(v)) for v in t.xyxy)
            cv2.rectangle(img, (x0, y0), (x1, y1), (b, g, r), 2)
            text = f"id {t.track_id}"
            if t.track_id in latest:
                pred = latest[t.track_id].prediction
                text += f" {pred.label} {pred.confidence:.2f} u={pred.u:.2f}"
            cv2.putText(img, text, (x0, max(12, y0 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (b, g, r), 1, cv2.LINE_AA)
        for pose in output.poses:
            r, g, b = track_color(pose.track_id)
            kp = np.asarray(pose.keypoints)
            for i, j in SKELETON_EDGES:
                if kp[i, 2] >= MIN_KEYPOINT_CONF and kp[j, 2] >= MIN_KEYPOINT_CONF:
                    cv2.line(img, (int(kp[i, 0]), int(kp[i, 1])), (int(kp[j, 0]), int(kp[j, 1])), (b, g, r), 1, cv2.LINE_AA)
    if command_text:
        cv2.putText(img, command_text, (8, img.shape[0] - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
    return img


class VideoTrialWriter:
    """Writes the robot camera with overlays of one trial as an MP4 (atomic)."""

    def __init__(self, path: Path | str, fps: float = 30.0):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fps = fps
        self._writer = None
        self._last = ""

    def begin_trial(self, spec, world) -> None:
        """Reset the caption; the writer opens on the first frame (its size)."""
        self._last = f"{spec.participant} {spec.gesture} take {spec.take}"
        self.fps = float(getattr(getattr(world, "config", None), "fps", self.fps))

    def on_frame(self, world, frame: Frame | None, output, command) -> None:
        """Append one annotated frame (dropped frames repeat nothing)."""
        import cv2

        if command is not None:
            self._last = f"t={world.t:.2f}s {command.behavior.value}"
        if frame is None:
            return
        img = draw_overlays(frame.rgb, output, self._last)
        if self._writer is None:
            self._tmp = self.path.with_name(f".{self.path.stem}.part.mp4")
            h, w = img.shape[:2]
            self._writer = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h))
            if not self._writer.isOpened():
                raise RuntimeError(f"video {self.path}: OpenCV could not open an mp4v writer")
        self._writer.write(img)

    def end_trial(self, record) -> None:
        """Close the file and move it into place."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None
            os.replace(self._tmp, self.path)
