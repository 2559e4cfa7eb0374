"""RTMW ONNX pose: 1.25 padding, aspect fix, affine crop, normalisation, colour order, SimCC decoding."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("onnxruntime")

from sg.core.types import Frame, Track  # noqa: E402
from sg.hardware.onnx_detector import ModelFileError  # noqa: E402
from sg.hardware.onnx_pose import OnnxPoseConfig, OnnxPoseEstimator, box_to_center_scale, decode_simcc  # noqa: E402

IN_W, IN_H = 192, 256  # the fake RTMW's input size (conftest)


def red_frame(depth: np.ndarray | None = None) -> Frame:
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[..., 0] = 255
    return Frame(rgb=rgb, t=1.5, index=7, depth=depth)


def test_box_padding_and_aspect_fix():
    center, scale = box_to_center_scale(np.array([100, 50, 200, 350]), 0.75)
    np.testing.assert_allclose(center, [150, 200])
    np.testing.assert_allclose(scale, [281.25, 375.0])  # 1.25 x (100, 300), then width enlarged to 0.75 * h
    _, wide = box_to_center_scale(np.array([0, 0, 400, 100]), 0.75)
    np.testing.assert_allclose(wide, [500.0, 500.0 / 0.75])  # height enlarged, never shrunk


def test_simcc_decoding_takes_argmax_over_split_ratio():
    sx = np.full((1, 2, 8), -1.0)
    sy = np.full((1, 2, 6), -1.0)
    sx[0, 0, 5], sy[0, 0, 3] = 0.8, 0.6
    sx[0, 1, 1], sy[0, 1, 0] = -0.2, -0.4
    locs, conf = decode_simcc(sx, sy, 2.0)
    np.testing.assert_allclose(locs[0], [[2.5, 1.5], [0.5, 0.0]])
    np.testing.assert_allclose(conf[0], [0.7, 0.0])  # mean of the maxima, clipped to [0, 1]


def test_pose_keypoints_land_at_known_image_positions(rtmw_path, rtmw_bins):
    BINS_X, BINS_Y = rtmw_bins
    est = OnnxPoseEstimator(OnnxPoseConfig(model_path=str(rtmw_path)))
    assert est.input_size == (IN_W, IN_H)
    tracks = [Track(3, np.array([100, 50, 200, 350], np.float32), 0.9), Track(8, np.array([400, 100, 500, 400], np.float32), 0.8)]
    poses = est.estimate(red_frame(), tracks)
    assert [p.track_id for p in poses] == [3, 8]
    kp = poses[0].keypoints
    assert kp.shape == (133, 3) and kp.dtype == np.float32
    # crop (0, 0) -> region corner; crop centre -> box centre; scale (281.25, 375) around (150, 200)
    np.testing.assert_allclose(kp[0, :2], [150 - 140.625, 200 - 187.5], atol=1e-3)
    np.testing.assert_allclose(kp[1, :2], [150, 200], atol=1e-3)
    np.testing.assert_allclose(kp[2, :2], [150 - 140.625 + 281.25 * (IN_W - 1) / IN_W, 200 - 187.5 + 375 * (IN_H - 1) / IN_H], atol=1e-3)
    expected = np.stack([BINS_X / 2 / IN_W * 281.25 + 150 - 140.625, BINS_Y / 2 / IN_H * 375 + 200 - 187.5], axis=1)
    np.testing.assert_allclose(kp[:, :2], expected, atol=1e-3)
    np.testing.assert_allclose(poses[1].keypoints[1, :2], [450, 250], atol=1e-3)
    np.testing.assert_array_equal(poses[0].xyxy, tracks[0].xyxy)


def test_pose_normalises_rgb_with_rgb_mean_std(rtmw_path):
    rgb_pose = OnnxPoseEstimator(OnnxPoseConfig(model_path=str(rtmw_path))).estimate(red_frame(), [Track(1, np.array([100, 50, 200, 350], np.float32), 1.0)])[0]
    # red pixel fed as R: (255 - 123.675) / 58.395 = 2.2489 -> peak 0.7249
    np.testing.assert_allclose(rgb_pose.keypoints[:, 2], 0.5 + 0.1 * (255 - 123.675) / 58.395, atol=1e-4)
    bgr_pose = OnnxPoseEstimator(OnnxPoseConfig(model_path=str(rtmw_path), color_order="bgr")).estimate(red_frame(), [Track(1, np.array([100, 50, 200, 350], np.float32), 1.0)])[0]
    np.testing.assert_allclose(bgr_pose.keypoints[:, 2], 0.5 + 0.1 * (0 - 123.675) / 58.395, atol=1e-4)


def test_distance_comes_from_depth_when_present_else_box_height(rtmw_path):
    est = OnnxPoseEstimator(OnnxPoseConfig(model_path=str(rtmw_path)))
    box = np.array([100, 50, 200, 350], np.float32)
    depth = np.full((480, 640), 6.0, np.float32)
    depth[50:350, 100:200] = 2.25
    with_depth = est.estimate(red_frame(depth), [Track(1, box, 1.0)])[0]
    assert with_depth.distance == pytest.approx(2.25)
    no_depth = est.estimate(red_frame(), [Track(1, box, 1.0)])[0]
    focal = 240 / np.tan(np.radians(42.5) / 2)
    assert no_depth.distance == pytest.approx(focal * 1.7 / 300, rel=1e-4)


def test_no_tracks_gives_no_poses(rtmw_path):
    assert OnnxPoseEstimator(OnnxPoseConfig(model_path=str(rtmw_path))).estimate(red_frame(), []) == []


def test_missing_pose_model_says_where_to_get_one(tmp_path):
    with pytest.raises(ModelFileError, match="end2end.onnx"):
        OnnxPoseEstimator(OnnxPoseConfig(model_path=str(tmp_path / "absent.onnx")))
