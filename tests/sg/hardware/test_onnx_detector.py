"""YOLO11n ONNX detector: letterbox, RGB / 255, (1, 84, 8400) decoding and our NMS, on a tiny exported model."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("onnxruntime")

from sg.core.types import Frame  # noqa: E402
from sg.hardware.onnx_detector import ModelFileError, OnnxDetector, OnnxDetectorConfig, letterbox  # noqa: E402

def test_letterbox_centres_the_image_and_scales_to_unit_range():
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[..., 0] = 255
    tensor, box = letterbox(rgb, 640)
    assert tensor.shape == (1, 3, 640, 640) and tensor.dtype == np.float32
    assert (box.ratio, box.pad_x, box.pad_y) == (1.0, 0.0, 80.0)
    assert tensor[0, 0, 320, 320] == pytest.approx(1.0)            # red, RGB order, / 255
    assert tensor[0, 2, 320, 320] == pytest.approx(0.0)
    assert tensor[0, 1, 5, 5] == pytest.approx(114 / 255)          # grey padding
    assert tensor[0, 0, 79, 0] == pytest.approx(114 / 255) and tensor[0, 0, 80, 0] == pytest.approx(1.0)


def test_letterbox_scales_a_large_frame_down():
    tensor, box = letterbox(np.zeros((720, 1280, 3), np.uint8), 640)
    assert box.ratio == pytest.approx(0.5) and box.pad_x == 0.0 and box.pad_y == 140.0
    back = box.to_image(np.array([[0.0, 140.0, 640.0, 500.0]]))
    np.testing.assert_allclose(back, [[0.0, 0.0, 1280.0, 720.0]])


def test_detector_decodes_person_boxes_in_image_pixels_with_nms(yolo_path):
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[..., 0] = 255  # red frame: anchor 0 scores 1.0, anchor 1 0.5
    det = OnnxDetector(OnnxDetectorConfig(model_path=str(yolo_path), score_threshold=0.3))
    out = det.detect(Frame(rgb=rgb, t=0.0))
    # anchor 0 in image pixels (pad_y 80); anchor 2 scored by the padding grey (0.447), its top clipped to the image
    assert len(out) == 2
    np.testing.assert_allclose(out.xyxy[0], [270.0, 140.0, 370.0, 340.0], atol=1e-4)
    assert out.score[0] == pytest.approx(1.0)
    np.testing.assert_allclose(out.xyxy[1], [20.0, 0.0, 60.0, 40.0], atol=1e-4)
    assert out.score[1] == pytest.approx(114 / 255, abs=1e-4)


def test_detector_reads_rgb_not_bgr(yolo_path):
    bgr_red = np.zeros((480, 640, 3), np.uint8)
    bgr_red[..., 2] = 255  # blue in RGB order: the person score of anchor 0 must be 0
    det = OnnxDetector(OnnxDetectorConfig(model_path=str(yolo_path), score_threshold=0.5))
    assert len(det.detect(Frame(rgb=bgr_red, t=0.0))) == 0


def test_detector_maps_boxes_back_from_a_downscaled_frame(yolo_path):
    rgb = np.zeros((720, 1280, 3), np.uint8)
    rgb[..., 0] = 255
    det = OnnxDetector(OnnxDetectorConfig(model_path=str(yolo_path), score_threshold=0.9))
    out = det.detect(Frame(rgb=rgb, t=0.0))
    np.testing.assert_allclose(out.xyxy, [[540.0, 160.0, 740.0, 560.0]], atol=1e-3)


def test_missing_model_file_says_where_to_get_one(tmp_path):
    with pytest.raises(ModelFileError, match="yolo export"):
        OnnxDetector(OnnxDetectorConfig(model_path=str(tmp_path / "absent.onnx")))


def test_input_size_mismatch_is_reported(yolo_path):
    with pytest.raises(ModelFileError, match="imgsz=640"):
        OnnxDetector(OnnxDetectorConfig(model_path=str(yolo_path), input_size=320))


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="input_size"):
        OnnxDetectorConfig(input_size=100)
    with pytest.raises(ValueError, match="score_threshold"):
        OnnxDetectorConfig(score_threshold=2.0)
