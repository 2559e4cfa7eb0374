"""YOLO11n person detection on ONNX Runtime (the standard Ultralytics export), implementing sg's Detector.

Export contract (docs/hardware.md, "YOLO11n person detector (ONNX)"): input (1, 3, S, S) float32 RGB / 255 with a centred
letterbox padded with 114; output (1, 84, A): rows 0-3 are cx, cy, w, h in letterboxed
input pixels, rows 4-83 the 80 COCO class scores (already sigmoided, no objectness).
Person is class 0. NMS is ours (``cv2.dnn.NMSBoxes``), so an export without NMS is expected.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sg.core.types import Detections, Frame

YOLO_MODEL_HINT = (
    "export one with Ultralytics on any machine: `pip install ultralytics && yolo export model=yolo11n.pt "
    "format=onnx imgsz=640` (gives yolo11n.onnx, output (1, 84, 8400), no NMS), then copy it to the robot"
)


class ModelFileError(ValueError):
    """A model file is missing or does not have the expected inputs/outputs."""


def import_onnxruntime():
    """onnxruntime, or an ImportError saying how to install it."""
    try:
        import onnxruntime
    except ImportError as exc:
        raise ImportError("the ONNX backends need onnxruntime: `pip install onnxruntime` (or onnxruntime-gpu on the robot)") from exc
    return onnxruntime


def open_session(path: str | Path, providers: tuple[str, ...], hint: str, threads: int = 0):
    """An onnxruntime InferenceSession, with a clear error when the file is missing or unreadable."""
    ort = import_onnxruntime()
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"model file {str(path)!r} not found; {hint}")
    options = ort.SessionOptions()
    if threads > 0:
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
    available = set(ort.get_available_providers())
    chosen = [p for p in providers if p in available] or ["CPUExecutionProvider"]
    try:
        return ort.InferenceSession(str(path), sess_options=options, providers=chosen)
    except Exception as exc:  # onnxruntime raises its own exception types for corrupt graphs
        raise ModelFileError(f"model file {str(path)!r} could not be loaded by onnxruntime: {exc}") from exc


@dataclass(frozen=True)
class OnnxDetectorConfig:
    """YOLO11n ONNX detector settings."""

    model_path: str = "models/yolo11n.onnx"
    input_size: int = 640
    score_threshold: float = 0.35
    nms_iou: float = 0.5
    max_detections: int = 20
    person_class: int = 0
    providers: tuple[str, ...] = ("CUDAExecutionProvider", "CPUExecutionProvider")
    threads: int = 0  # 0 = onnxruntime's default

    def __post_init__(self) -> None:
        if self.input_size <= 0 or self.input_size % 32:
            raise ValueError(f"OnnxDetectorConfig.input_size must be a positive multiple of 32, got {self.input_size}")
        if not 0.0 <= self.score_threshold <= 1.0:
            raise ValueError(f"OnnxDetectorConfig.score_threshold must be in [0, 1], got {self.score_threshold}")
        if not 0.0 < self.nms_iou <= 1.0:
            raise ValueError(f"OnnxDetectorConfig.nms_iou must be in (0, 1], got {self.nms_iou}")


@dataclass(frozen=True)
class Letterbox:
    """How an image was fitted into the square model input: input = image * ratio + pad."""

    ratio: float
    pad_x: float
    pad_y: float

    def to_image(self, xyxy: np.ndarray) -> np.ndarray:
        """Map boxes from model-input pixels back to image pixels."""
        out = xyxy.astype(np.float32).copy()
        out[:, [0, 2]] = (out[:, [0, 2]] - self.pad_x) / self.ratio
        out[:, [1, 3]] = (out[:, [1, 3]] - self.pad_y) / self.ratio
        return out


def letterbox(rgb: np.ndarray, size: int) -> tuple[np.ndarray, Letterbox]:
    """Resize keeping aspect into a centred ``size`` x ``size`` canvas of 114; returns NCHW float32 RGB / 255."""
    h, w = rgb.shape[:2]
    ratio = min(size / h, size / w)
    new_w, new_h = int(round(w * ratio)), int(round(h * ratio))
    pad_x, pad_y = (size - new_w) / 2.0, (size - new_h) / 2.0
    resized = cv2.resize(rgb, (new_w, new_h), interpolation=cv2.INTER_LINEAR) if (new_w, new_h) != (w, h) else rgb
    top, left = int(round(pad_y - 0.1)), int(round(pad_x - 0.1))  # Ultralytics' rounding of odd padding
    canvas = np.full((size, size, 3), 114, np.uint8)
    canvas[top:top + new_h, left:left + new_w] = resized
    tensor = canvas.transpose(2, 0, 1)[None].astype(np.float32) / 255.0
    return np.ascontiguousarray(tensor), Letterbox(ratio, float(left), float(top))


def decode_yolo(output: np.ndarray, box: Letterbox, config: OnnxDetectorConfig, image_size: tuple[int, int]) -> Detections:
    """(1, 84, A) raw output -> person Detections in image pixels, after score threshold and NMS."""
    if output.ndim != 3 or output.shape[0] != 1 or output.shape[1] < 5 + config.person_class:
        raise ModelFileError(f"detector output has shape {output.shape}, expected (1, 84, anchors) from a YOLO11 export without NMS")
    pred = output[0].T  # (A, 84)
    scores = pred[:, 4 + config.person_class]
    keep = scores >= config.score_threshold
    if not np.any(keep):
        return Detections.empty()
    pred, scores = pred[keep], scores[keep]
    cx, cy, bw, bh = pred[:, 0], pred[:, 1], pred[:, 2], pred[:, 3]
    xyxy = np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=1)
    xyxy = box.to_image(xyxy)
    width, height = image_size
    xyxy[:, [0, 2]] = np.clip(xyxy[:, [0, 2]], 0, width)
    xyxy[:, [1, 3]] = np.clip(xyxy[:, [1, 3]], 0, height)
    xywh = np.concatenate([xyxy[:, :2], xyxy[:, 2:] - xyxy[:, :2]], axis=1)
    visible = (xywh[:, 2] > 1.0) & (xywh[:, 3] > 1.0)  # boxes entirely in the letterbox pad collapse when clipped
    xyxy, xywh, scores = xyxy[visible], xywh[visible], scores[visible]
    idx = cv2.dnn.NMSBoxes(xywh.tolist(), scores.astype(float).tolist(), config.score_threshold, config.nms_iou, top_k=config.max_detections)
    idx = np.asarray(idx, dtype=np.int64).reshape(-1)[: config.max_detections]
    return Detections(xyxy[idx].astype(np.float32), scores[idx].astype(np.float32))


class OnnxDetector:
    """YOLO11n person detector on ONNX Runtime."""

    def __init__(self, config: OnnxDetectorConfig = OnnxDetectorConfig()):
        self.config = config
        self._session = open_session(config.model_path, config.providers, YOLO_MODEL_HINT, config.threads)
        inp = self._session.get_inputs()[0]
        shape = list(inp.shape)
        if len(shape) != 4 or (isinstance(shape[1], int) and shape[1] != 3):
            raise ModelFileError(f"model file {config.model_path!r}: input {inp.name!r} has shape {shape}, expected (1, 3, S, S)")
        if isinstance(shape[2], int) and shape[2] != config.input_size:
            raise ModelFileError(
                f"model file {config.model_path!r} was exported at imgsz={shape[2]} but OnnxDetectorConfig.input_size={config.input_size}"
            )
        self._input_name = inp.name

    def detect(self, frame: Frame) -> Detections:
        """Person boxes (xyxy image pixels) and scores."""
        tensor, box = letterbox(frame.rgb, self.config.input_size)
        output = self._session.run(None, {self._input_name: tensor})[0]
        return decode_yolo(np.asarray(output), box, self.config, frame.size)
