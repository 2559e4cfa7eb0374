"""Cameras: OpenCV on a recorded video file and stream URL, RealSense on a virtual software device, distance helpers."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest

from sg.core.interfaces import Camera
from sg.hardware.cameras import (
    CameraConfigError,
    CameraNotFoundError,
    OpenCVCamera,
    OpenCVCameraConfig,
    RealSenseCamera,
    RealSenseCameraConfig,
    distance_from_depth,
)

COLORS_RGB = [(255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0), (0, 255, 255)]


@pytest.fixture()
def video(tmp_path):
    path = tmp_path / "session.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    for r, g, b in COLORS_RGB:
        writer.write(np.full((48, 64, 3), (b, g, r), np.uint8))  # VideoWriter takes BGR
    writer.release()
    return path


def test_video_file_frames_are_rgb_in_order_with_media_timestamps(video):
    with OpenCVCamera(OpenCVCameraConfig(source=str(video))) as cam:
        assert isinstance(cam, Camera)
        frames = [cam.read() for _ in COLORS_RGB]
        with pytest.raises(EOFError, match="ended after 5 frames"):
            cam.read()
    for frame, color in zip(frames, COLORS_RGB):
        assert frame.rgb.shape == (48, 64, 3) and frame.rgb.dtype == np.uint8 and frame.depth is None
        np.testing.assert_allclose(frame.rgb[24, 32], color, atol=6)  # MJPG is lossy
    assert [f.index for f in frames] == [0, 1, 2, 3, 4]
    assert [f.t for f in frames] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])


def test_video_file_can_loop(video):
    with OpenCVCamera(OpenCVCameraConfig(source=str(video), loop=True)) as cam:
        frames = [cam.read() for _ in range(7)]
    np.testing.assert_allclose(frames[5].rgb[0, 0], COLORS_RGB[0], atol=6)
    assert frames[6].index == 6


def test_realtime_replay_hands_out_frames_no_earlier_than_their_media_time(video):
    # a replay driving a real robot: frame k leaves at or after k / fps on the wall clock, stamped with media time
    with OpenCVCamera(OpenCVCameraConfig(source=str(video), realtime=True)) as cam:
        t0 = time.monotonic()
        out = [(cam.read(), time.monotonic() - t0) for _ in COLORS_RGB]
    for frame, wall in out:
        assert wall >= frame.t - 0.01
    assert [f.t for f, _ in out] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])


def test_stream_source_is_read_by_a_thread_and_times_out_when_it_stalls(video):
    # a URL goes the live-stream path: background grabbing, wall-clock stamps, read timeout
    cam = OpenCVCamera(OpenCVCameraConfig(source=f"file://{video}", read_timeout_s=0.3))
    try:
        t0 = time.monotonic()
        first = cam.read()
        assert first.rgb.shape == (48, 64, 3) and t0 - 1.0 <= first.t <= time.monotonic()
        with pytest.raises(TimeoutError, match="no frame within 0.3 s"):
            for _ in range(10):  # the file ends, so the stream stalls
                cam.read()
    finally:
        cam.close()
        cam.close()


def test_missing_sources_raise_camera_not_found(tmp_path):
    with pytest.raises(CameraNotFoundError, match="does not exist"):
        OpenCVCamera(OpenCVCameraConfig(source=str(tmp_path / "nope.mp4")))
    with pytest.raises(CameraNotFoundError, match="could not open camera source 57"):
        OpenCVCamera(OpenCVCameraConfig(source=57))


def test_bad_camera_config_names_the_field():
    with pytest.raises(CameraConfigError, match="read_timeout_s"):
        OpenCVCameraConfig(read_timeout_s=0)
    with pytest.raises(CameraConfigError, match="source"):
        OpenCVCameraConfig(source=1.5)
    with pytest.raises(CameraConfigError, match="fps"):
        RealSenseCameraConfig(fps=0)


# --- RealSense on rs.software_device ------------------------------------------------------

W, H = 64, 48


class VirtualRealSense:
    """A software RealSense with colour (rgb8) and depth (z16, 1 mm units) streams, frames pushed by a thread."""

    def __init__(self, rs, depth_mm: int = 2000):
        self.rs = rs
        self.device = rs.software_device()
        self.color_sensor = self.device.add_sensor("Color")
        self.depth_sensor = self.device.add_sensor("Depth")
        intr = rs.intrinsics()
        intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = W, H, 50.0, 50.0, W / 2, H / 2
        intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
        self.color_profile = self.color_sensor.add_video_stream(self._stream(rs.stream.color, rs.format.rgb8, 3, 0, intr))
        self.depth_profile = self.depth_sensor.add_video_stream(self._stream(rs.stream.depth, rs.format.z16, 2, 1, intr))
        self.depth_sensor.add_read_only_option(rs.option.depth_units, 0.001)
        extr = rs.extrinsics()
        extr.rotation, extr.translation = [1, 0, 0, 0, 1, 0, 0, 0, 1], [0, 0, 0]
        self.depth_profile.register_extrinsics_to(self.color_profile, extr)
        self.device.create_matcher(rs.matchers.default)
        self.syncer = rs.syncer()
        self.color_sensor.open(self.color_profile)
        self.depth_sensor.open(self.depth_profile)
        self.color_sensor.start(self.syncer)
        self.depth_sensor.start(self.syncer)
        self.depth_mm = depth_mm
        self.pushed = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._push, daemon=True)

    def _stream(self, kind, fmt, bpp, uid, intr):
        s = self.rs.video_stream()
        s.type, s.index, s.uid, s.width, s.height, s.fps, s.bpp, s.fmt, s.intrinsics = kind, 0, uid, W, H, 30, bpp, fmt, intr
        return s

    def _frame(self, pixels, bpp, i, profile):
        f = self.rs.software_video_frame()
        f.pixels, f.stride, f.bpp = pixels, W * bpp, bpp
        f.timestamp, f.domain, f.frame_number = i * 1000.0 / 30.0, self.rs.timestamp_domain.hardware_clock, i
        f.profile = profile.as_video_stream_profile()
        return f

    def _push(self):
        while not self._stop.is_set() and self.pushed < 60:
            i = self.pushed
            rgb = np.zeros((H, W, 3), np.uint8)
            rgb[..., 0] = 200  # red: checks colour order
            rgb[0, 0, 1] = i   # frame counter in the green channel
            self.color_sensor.on_video_frame(self._frame(rgb, 3, i, self.color_profile))
            self.depth_sensor.on_video_frame(self._frame(np.full((H, W), self.depth_mm, np.uint16), 2, i, self.depth_profile))
            self.pushed += 1
            time.sleep(1 / 30)

    def start(self):
        self._thread.start()

    def stop(self):
        self._stop.set()
        self._thread.join()
        for sensor in (self.color_sensor, self.depth_sensor):
            sensor.stop()
            sensor.close()


def test_realsense_colour_and_aligned_depth_from_a_virtual_device():
    rs = pytest.importorskip("pyrealsense2", exc_type=ImportError)  # also when libusb is missing
    virtual = VirtualRealSense(rs, depth_mm=2350)
    ticks = iter(np.arange(100.0, 200.0, 1.0))
    cam = RealSenseCamera.from_syncer(virtual.syncer, 0.001, RealSenseCameraConfig(width=W, height=H, read_timeout_s=2.0), clock=lambda: float(next(ticks)))
    virtual.start()
    try:
        frames = [cam.read() for _ in range(4)]
    finally:
        virtual.stop()
    for f in frames:
        assert f.rgb.shape == (H, W, 3) and f.rgb.dtype == np.uint8
        assert f.rgb[10, 10, 0] == 200 and f.rgb[10, 10, 2] == 0
        assert f.depth is not None and f.depth.shape == (H, W) and f.depth.dtype == np.float32
        assert f.depth[H // 2, W // 2] == pytest.approx(2.35, abs=1e-3)
    counters = [int(f.rgb[0, 0, 1]) for f in frames]
    assert counters == sorted(counters) and len(set(counters)) == 4
    assert [f.index for f in frames] == [0, 1, 2, 3]
    assert [f.t for f in frames] == [100.0, 101.0, 102.0, 103.0]
    # nothing is pushed any more: the read times out instead of hanging
    cam.config = RealSenseCameraConfig(width=W, height=H, read_timeout_s=0.2)
    with pytest.raises(TimeoutError):
        cam.read()
    cam.close()


def test_realsense_without_a_device_says_so():
    rs = pytest.importorskip("pyrealsense2", exc_type=ImportError)  # also when libusb is missing
    if len(rs.context().query_devices()) > 0:
        pytest.skip("a real RealSense is connected")
    with pytest.raises(CameraNotFoundError, match="no RealSense device connected"):
        RealSenseCamera(RealSenseCameraConfig())


# --- distance helpers ---------------------------------------------------------------------


def test_distance_from_depth_uses_torso_keypoints_then_the_box_centre():
    depth = np.full((480, 640), 5.0, np.float32)
    depth[100:400, 250:350] = 2.0        # the person's silhouette inside a wider box
    depth[150:160, 200:220] = 0.0        # invalid pixels are ignored
    box = np.array([200, 100, 400, 400], np.float32)
    assert distance_from_depth(depth, box) == pytest.approx(2.0)
    kp = np.zeros((133, 3), np.float32)
    kp[[5, 6, 11, 12]] = [(280, 150, 0.9), (320, 150, 0.9), (285, 300, 0.9), (315, 300, 0.9)]
    depth_kp = depth.copy()
    depth_kp[140:160, 270:330] = 1.8     # the shoulders are nearer than the belly
    depth_kp[290:310, 270:330] = 1.8
    assert distance_from_depth(depth_kp, box, kp) == pytest.approx(1.8)
    assert np.isnan(distance_from_depth(np.zeros((480, 640), np.float32), box))

