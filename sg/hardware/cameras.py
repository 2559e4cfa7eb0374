"""Real cameras behind sg's Camera interface (OpenCV sources, Intel RealSense), and person distance.

Both cameras return ``Frame`` with RGB uint8 pixels and a timestamp from one clock
(``time.monotonic`` by default, the clock the robot's watchdog uses); ``read`` raises
``TimeoutError`` when no frame arrives within ``read_timeout_s``. Opening a missing device
raises ``CameraNotFoundError`` saying what was tried.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from sg.core.types import Frame

MIN_DEPTH_PIXELS = 20  # fewer valid depth pixels on a person than this: distance unknown


class CameraError(ConnectionError):
    """A camera could not be opened or stopped delivering frames."""


class CameraNotFoundError(CameraError):
    """The requested device, stream or file does not exist."""


class CameraConfigError(ValueError):
    """A camera configuration field is invalid."""


# --- OpenCV ------------------------------------------------------------------------------


@dataclass(frozen=True)
class OpenCVCameraConfig:
    """An OpenCV source: USB index (``0``), RTSP/HTTP URL, or a video file path."""

    source: int | str = 0
    width: int | None = None          # requested capture size (live devices only)
    height: int | None = None
    fps: float | None = None          # requested capture rate (live devices only)
    read_timeout_s: float = 1.0
    loop: bool = False                # video files: start again at the end instead of EOFError
    realtime: bool = False            # video files: hand out each frame no earlier than its media time on the wall
                                      # clock (a replay that drives a real robot, whose clock is the wall's)

    def __post_init__(self) -> None:
        if isinstance(self.source, bool) or not isinstance(self.source, (int, str)):
            raise CameraConfigError(f"OpenCVCameraConfig.source must be a device index or a path/URL, got {self.source!r}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if value is not None and value <= 0:
                raise CameraConfigError(f"OpenCVCameraConfig.{name} must be positive, got {value}")
        if self.fps is not None and self.fps <= 0:
            raise CameraConfigError(f"OpenCVCameraConfig.fps must be positive, got {self.fps}")
        if not self.read_timeout_s > 0:
            raise CameraConfigError(f"OpenCVCameraConfig.read_timeout_s must be positive, got {self.read_timeout_s}")

    @property
    def is_file(self) -> bool:
        """True when the source is a local video file (not a device index or a stream URL)."""
        return isinstance(self.source, str) and "://" not in self.source


class OpenCVCamera:
    """Frames from ``cv2.VideoCapture``; live sources are read by a background thread (latest frame wins).

    A video file is read frame by frame in order, timestamped with its media time, so a
    recorded session replays deterministically; ``read`` raises ``EOFError`` at its end. With
    ``realtime`` a frame is not returned before its media time has passed since the first frame
    (a slower reader is not waited for: its frames keep their media times).
    """

    def __init__(self, config: OpenCVCameraConfig = OpenCVCameraConfig(), clock: Callable[[], float] = time.monotonic):
        self.config = config
        self._clock = clock
        self._index = 0
        self._wall_origin: float | None = None   # realtime replay: wall time of media time 0
        if config.is_file and not Path(str(config.source)).is_file():
            raise CameraNotFoundError(f"video file {config.source!r} does not exist")
        self._cap = cv2.VideoCapture(config.source)
        if not self._cap.isOpened():
            self._cap.release()
            hint = "check `ls /dev/video*` and the index" if isinstance(config.source, int) else "check the URL/path and codec"
            raise CameraNotFoundError(f"OpenCV could not open camera source {config.source!r} ({hint})")
        if not config.is_file:
            self._apply_settings()
        self._latest: tuple[np.ndarray, float] | None = None
        self._cond = threading.Condition()
        self._running = True
        self._thread: threading.Thread | None = None
        if not config.is_file:
            self._thread = threading.Thread(target=self._grab_loop, name=f"OpenCVCamera({config.source})", daemon=True)
            self._thread.start()

    def _apply_settings(self) -> None:
        """Request size and rate; check the device actually took them (a silent fallback would skew timing)."""
        cfg = self.config
        for prop, value, name in ((cv2.CAP_PROP_FRAME_WIDTH, cfg.width, "width"), (cv2.CAP_PROP_FRAME_HEIGHT, cfg.height, "height"), (cv2.CAP_PROP_FPS, cfg.fps, "fps")):
            if value is None:
                continue
            self._cap.set(prop, float(value))
            actual = self._cap.get(prop)
            if actual <= 0:  # the backend cannot report this property: nothing to verify against
                continue
            if not math.isclose(actual, float(value), rel_tol=0.02):
                self._cap.release()
                raise CameraError(f"camera {cfg.source!r} refused {name}={value} (actual={actual})")

    def _grab_loop(self) -> None:
        while self._running:
            ok, bgr = self._cap.read()
            if not ok:
                time.sleep(0.005)  # a live stream hiccup: keep trying until read() times out
                continue
            with self._cond:
                self._latest = (bgr, self._clock())
                self._cond.notify_all()

    def read(self) -> Frame:
        """The next frame (files) or the newest frame not yet returned (live sources)."""
        if self.config.is_file:
            return self._read_file()
        with self._cond:
            if not self._cond.wait_for(lambda: self._latest is not None, timeout=self.config.read_timeout_s):
                raise TimeoutError(f"camera {self.config.source!r}: no frame within {self.config.read_timeout_s} s")
            bgr, t = self._latest
            self._latest = None
        return self._frame(bgr, t)

    def _read_file(self) -> Frame:
        ok, bgr = self._cap.read()
        if not ok and self.config.loop and self._index > 0:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, bgr = self._cap.read()
        if not ok:
            raise EOFError(f"video file {self.config.source!r} ended after {self._index} frames")
        fps = self._cap.get(cv2.CAP_PROP_FPS) or 30.0
        # media time, not CAP_PROP_POS_MSEC: that one is backend-dependent after a seek
        t = self._index / fps
        if self.config.realtime:
            now = time.monotonic()
            if self._wall_origin is None:
                self._wall_origin = now - t
            elif self._wall_origin + t > now:
                time.sleep(self._wall_origin + t - now)
        return self._frame(bgr, t)

    def _frame(self, bgr: np.ndarray, t: float) -> Frame:
        frame = Frame(rgb=np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)), t=float(t), index=self._index)
        self._index += 1
        return frame

    def close(self) -> None:
        """Stop the reader thread and release the device (safe to call twice)."""
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._cap.release()

    def __enter__(self) -> "OpenCVCamera":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --- RealSense ---------------------------------------------------------------------------


@dataclass(frozen=True)
class RealSenseCameraConfig:
    """An Intel RealSense colour stream plus depth aligned to it."""

    width: int = 640
    height: int = 480
    fps: int = 30
    serial: str | None = None        # pick one device when several are connected
    depth: bool = True
    read_timeout_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("width", "height", "fps"):
            if getattr(self, name) <= 0:
                raise CameraConfigError(f"RealSenseCameraConfig.{name} must be positive, got {getattr(self, name)}")
        if not self.read_timeout_s > 0:
            raise CameraConfigError(f"RealSenseCameraConfig.read_timeout_s must be positive, got {self.read_timeout_s}")


def import_pyrealsense2():
    """pyrealsense2, or an ImportError saying how to install it."""
    try:
        import pyrealsense2 as rs
    except ImportError as exc:  # also raised when libusb is missing
        raise ImportError(
            "RealSenseCamera needs pyrealsense2: `pip install pyrealsense2` (and on Debian/Ubuntu "
            f"`apt-get install libusb-1.0-0`); import failed with: {exc}"
        ) from exc
    return rs


class RealSenseCamera:
    """Colour + aligned depth (metres) from a RealSense pipeline, or from any frame syncer (virtual devices)."""

    def __init__(
        self,
        config: RealSenseCameraConfig = RealSenseCameraConfig(),
        clock: Callable[[], float] = time.monotonic,
        *,
        _source: tuple[Callable[[int], object], float, Callable[[], None]] | None = None,
    ):
        self.config = config
        self._clock = clock
        self._index = 0
        self._rs = rs = import_pyrealsense2()
        if _source is None:
            _source = self._start_pipeline(rs)
        self._wait, self._depth_scale, self._stop = _source
        self._align = rs.align(rs.stream.color)

    @classmethod
    def from_syncer(cls, syncer, depth_scale: float, config: RealSenseCameraConfig = RealSenseCameraConfig(), clock: Callable[[], float] = time.monotonic) -> "RealSenseCamera":
        """Read framesets from an ``rs.syncer`` fed by started sensors (e.g. an ``rs.software_device``)."""
        return cls(config, clock, _source=(syncer.wait_for_frames, float(depth_scale), lambda: None))

    def _start_pipeline(self, rs):
        cfg = self.config
        devices = rs.context().query_devices()
        serials = [d.get_info(rs.camera_info.serial_number) for d in devices]
        if not serials:
            raise CameraNotFoundError("no RealSense device connected (check the USB 3 cable and `rs-enumerate-devices`)")
        if cfg.serial is not None and cfg.serial not in serials:
            raise CameraNotFoundError(f"RealSense serial {cfg.serial!r} not connected; found {serials}")
        rs_cfg = rs.config()
        if cfg.serial is not None:
            rs_cfg.enable_device(cfg.serial)
        rs_cfg.enable_stream(rs.stream.color, cfg.width, cfg.height, rs.format.rgb8, cfg.fps)
        if cfg.depth:
            rs_cfg.enable_stream(rs.stream.depth, cfg.width, cfg.height, rs.format.z16, cfg.fps)
        pipeline = rs.pipeline()
        try:
            profile = pipeline.start(rs_cfg)
        except RuntimeError as exc:
            raise CameraError(f"RealSense refused {cfg.width}x{cfg.height}@{cfg.fps}: {exc}") from exc
        scale = profile.get_device().first_depth_sensor().get_depth_scale() if cfg.depth else 0.0
        return pipeline.wait_for_frames, float(scale), pipeline.stop

    def read(self) -> Frame:
        """The next colour frame with depth aligned to it (``depth`` None when depth is off)."""
        deadline = time.monotonic() + self.config.read_timeout_s
        while True:
            remaining_ms = int(max(1.0, (deadline - time.monotonic()) * 1000.0))
            try:
                frames = self._wait(remaining_ms)
            except RuntimeError as exc:  # librealsense reports a timeout as RuntimeError
                raise TimeoutError(f"RealSense: no frame within {self.config.read_timeout_s} s ({exc})") from exc
            color = frames.get_color_frame()
            depth = frames.get_depth_frame() if self.config.depth else None
            # a syncer may hand out a lone depth or colour frame before the pair is matched
            if color and (depth or not self.config.depth):
                break
            if time.monotonic() >= deadline:
                raise TimeoutError(f"RealSense: no complete colour+depth frameset within {self.config.read_timeout_s} s")
        t = self._clock()
        depth_m = None
        if self.config.depth:
            frames = self._align.process(frames)
            color = frames.get_color_frame()
            depth_m = np.asanyarray(frames.get_depth_frame().get_data()).astype(np.float32) * np.float32(self._depth_scale)
        rgb = np.array(np.asanyarray(color.get_data()), dtype=np.uint8, copy=True)
        frame = Frame(rgb=rgb, t=float(t), index=self._index, depth=depth_m)
        self._index += 1
        return frame

    def close(self) -> None:
        """Stop streaming (safe to call twice)."""
        stop, self._stop = self._stop, (lambda: None)
        try:
            stop()
        except RuntimeError:
            pass  # already stopped

    def __enter__(self) -> "RealSenseCamera":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --- person distance ---------------------------------------------------------------------


def distance_from_depth(depth: np.ndarray, xyxy: np.ndarray, keypoints: np.ndarray | None = None, min_conf: float = 0.3) -> float:
    """Metres to a person: median depth at confident torso keypoints, else over the box's central patch.

    The central patch (middle half of the width, 20-60% of the height) lies on the torso for
    a standing person, so background pixels beside the arms and legs do not pull the median.
    Returns nan when fewer than ``MIN_DEPTH_PIXELS`` valid depth pixels are found.
    """
    h, w = depth.shape[:2]
    x1, y1, x2, y2 = (float(v) for v in xyxy)
    samples: list[np.ndarray] = []
    if keypoints is not None:
        torso = keypoints[[5, 6, 11, 12]]  # shoulders and hips
        for x, y, c in torso:
            # a keypoint outside its own box is a pose failure; its depth would be the background's
            if c >= min_conf and max(0.0, x1) <= x < min(w, x2) and max(0.0, y1) <= y < min(h, y2):
                xi, yi = int(x), int(y)
                samples.append(depth[max(0, yi - 2):yi + 3, max(0, xi - 2):xi + 3].ravel())
    values = np.concatenate(samples) if samples else np.zeros(0, np.float32)
    values = values[np.isfinite(values) & (values > 0)]
    if values.size < MIN_DEPTH_PIXELS:
        bw, bh = x2 - x1, y2 - y1
        cx1, cx2 = int(max(0, x1 + 0.25 * bw)), int(min(w, x2 - 0.25 * bw))
        cy1, cy2 = int(max(0, y1 + 0.2 * bh)), int(min(h, y1 + 0.6 * bh))
        values = depth[cy1:cy2, cx1:cx2].ravel()
        values = values[np.isfinite(values) & (values > 0)]
    if values.size < MIN_DEPTH_PIXELS:
        return float("nan")
    return float(np.median(values))
