"""RTMW whole-body pose (top-down, SimCC) on ONNX Runtime, implementing sg's PoseEstimator.

Model contract (docs/hardware.md, "RTMW whole-body pose (ONNX)"): input (N, 3, H, W) float32, normalised
``(pixel - mean) / std``; outputs ``simcc_x`` (N, 133, W * 2) and ``simcc_y`` (N, 133, H * 2).
Each track box is padded by 1.25, widened or heightened (never shrunk) to the model's
aspect ratio, and warped without rotation to the input size.

Colour order, decided deliberately: RTMW was trained with ``bgr_to_rgb=True``, i.e. on RGB
pixels with RGB-ordered mean/std, so we feed RGB. rtmlib and mmpose's ONNX example pass BGR
frames instead (rtmlib issue #48); ``color_order="bgr"`` reproduces them if a model turns out
to expect that.

Output is exactly what the sim's pose sensor produces: ``PersonPose`` with (133, 3) image
pixels + confidence in [0, 1], face (yaw, pitch, conf) from ``sg.hardware.face``, and the
distance from aligned depth when the frame has it, else from the box height.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from sg.core.skeleton import NUM_WHOLEBODY
from sg.core.types import Frame, PersonPose, Track
from sg.hardware.cameras import distance_from_depth
from sg.hardware.face import face_pose_from_keypoints
from sg.hardware.onnx_detector import ModelFileError, open_session
from sg.perception.camera_model import D435_COLOR, PinholeCamera

RTMW_MODEL_HINT = (
    "download an RTMW whole-body SDK zip on a machine with internet, e.g. "
    "rtmw-dw-x-l_simcc-cocktail14_270e-256x192_20231122.zip from "
    "download.openmmlab.com/mmpose/v1/projects/rtmw/onnx_sdk/, unzip it and pass its end2end.onnx"
)


@dataclass(frozen=True)
class OnnxPoseConfig:
    """RTMW ONNX pose estimator settings (defaults: RTMW-l 256x192, the rtmlib 'balanced' model)."""

    model_path: str = "models/rtmw-l-256x192.onnx"
    input_size: tuple[int, int] | None = None   # (w, h); None = read it from the model's input shape
    box_padding: float = 1.25
    simcc_split_ratio: float = 2.0
    mean: tuple[float, float, float] = (123.675, 116.28, 103.53)   # RGB order
    std: tuple[float, float, float] = (58.395, 57.12, 57.375)
    color_order: str = "rgb"                    # what the network is fed; see module docstring
    camera: PinholeCamera = D435_COLOR          # for the box-height distance fallback (any capture size)
    providers: tuple[str, ...] = ("CUDAExecutionProvider", "CPUExecutionProvider")
    threads: int = 0

    def __post_init__(self) -> None:
        if self.color_order not in ("rgb", "bgr"):
            raise ValueError(f"OnnxPoseConfig.color_order must be 'rgb' or 'bgr', got {self.color_order!r}")
        if not self.box_padding >= 1.0:
            raise ValueError(f"OnnxPoseConfig.box_padding must be >= 1, got {self.box_padding}")
        if not self.simcc_split_ratio > 0:
            raise ValueError(f"OnnxPoseConfig.simcc_split_ratio must be positive, got {self.simcc_split_ratio}")
        if self.input_size is not None and (len(self.input_size) != 2 or min(self.input_size) <= 0):
            raise ValueError(f"OnnxPoseConfig.input_size must be (w, h) positive, got {self.input_size}")


def box_to_center_scale(xyxy: np.ndarray, aspect: float, padding: float = 1.25) -> tuple[np.ndarray, np.ndarray]:
    """Box -> (centre, scale) in pixels: padded, then the short side enlarged to ``aspect`` = w / h."""
    x1, y1, x2, y2 = (float(v) for v in xyxy)
    center = np.array([(x1 + x2) / 2.0, (y1 + y2) / 2.0], np.float32)
    w, h = (x2 - x1) * padding, (y2 - y1) * padding
    if w > h * aspect:
        h = w / aspect
    else:
        w = h * aspect
    return center, np.array([w, h], np.float32)


def crop_affine(center: np.ndarray, scale: np.ndarray, input_size: tuple[int, int]) -> np.ndarray:
    """2x3 affine that maps the (centre, scale) region onto the model input (no rotation)."""
    in_w, in_h = input_size
    sx, sy = in_w / float(scale[0]), in_h / float(scale[1])
    return np.array([[sx, 0.0, in_w / 2.0 - sx * center[0]], [0.0, sy, in_h / 2.0 - sy * center[1]]], np.float32)


def decode_simcc(simcc_x: np.ndarray, simcc_y: np.ndarray, split_ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """(N, K, Wx), (N, K, Wy) -> locations (N, K, 2) in input-crop pixels and confidence (N, K) in [0, 1].

    Confidence is rtmlib's 0.5 * (max_x + max_y) on the raw outputs, clipped to [0, 1]
    (the raw values of RTMW are already about in that range).
    """
    x_idx, y_idx = np.argmax(simcc_x, axis=-1), np.argmax(simcc_y, axis=-1)
    locs = np.stack([x_idx, y_idx], axis=-1).astype(np.float32) / np.float32(split_ratio)
    conf = 0.5 * (np.max(simcc_x, axis=-1) + np.max(simcc_y, axis=-1))
    return locs, np.clip(conf, 0.0, 1.0).astype(np.float32)


class OnnxPoseEstimator:
    """Top-down RTMW whole-body keypoints for each track, all crops in one batched run when the model allows."""

    def __init__(self, config: OnnxPoseConfig = OnnxPoseConfig()):
        self.config = config
        self._session = open_session(config.model_path, config.providers, RTMW_MODEL_HINT, config.threads)
        inp = self._session.get_inputs()[0]
        shape = list(inp.shape)
        if len(shape) != 4:
            raise ModelFileError(f"model file {config.model_path!r}: input {inp.name!r} has shape {shape}, expected (N, 3, H, W)")
        if config.input_size is not None:
            self.input_size = tuple(int(v) for v in config.input_size)
        elif isinstance(shape[2], int) and isinstance(shape[3], int):
            self.input_size = (int(shape[3]), int(shape[2]))
        else:
            raise ModelFileError(f"model file {config.model_path!r} has a dynamic input size {shape}; set OnnxPoseConfig.input_size")
        outputs = self._session.get_outputs()
        if len(outputs) < 2:
            raise ModelFileError(f"model file {config.model_path!r} has {len(outputs)} output(s), expected simcc_x and simcc_y")
        self._input_name = inp.name
        self._batched = not isinstance(shape[0], int) or shape[0] != 1
        self._mean = np.array(config.mean, np.float32)
        self._std = np.array(config.std, np.float32)

    def preprocess(self, rgb: np.ndarray, xyxy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One crop: (3, H, W) float32 network input, centre and scale of the region it covers."""
        in_w, in_h = self.input_size
        center, scale = box_to_center_scale(xyxy, in_w / in_h, self.config.box_padding)
        crop = cv2.warpAffine(rgb, crop_affine(center, scale, self.input_size), (in_w, in_h), flags=cv2.INTER_LINEAR)
        if self.config.color_order == "bgr":
            crop = crop[..., ::-1]
        x = (crop.astype(np.float32) - self._mean) / self._std
        return np.ascontiguousarray(x.transpose(2, 0, 1)), center, scale

    def _run(self, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._batched:
            sx, sy = self._session.run(None, {self._input_name: batch})[:2]
            return np.asarray(sx), np.asarray(sy)
        outs = [self._session.run(None, {self._input_name: batch[i:i + 1]})[:2] for i in range(len(batch))]
        return np.concatenate([o[0] for o in outs]), np.concatenate([o[1] for o in outs])

    def estimate(self, frame: Frame, tracks: Sequence[Track]) -> list[PersonPose]:
        """One PersonPose per track, in track order."""
        if not tracks:
            return []
        crops, centers, scales = zip(*(self.preprocess(frame.rgb, t.xyxy) for t in tracks))
        simcc_x, simcc_y = self._run(np.stack(crops))
        if simcc_x.shape[1] != NUM_WHOLEBODY or simcc_y.shape[1] != NUM_WHOLEBODY:
            raise ModelFileError(f"model file {self.config.model_path!r} outputs {simcc_x.shape[1]} keypoints, expected {NUM_WHOLEBODY} (COCO-WholeBody)")
        locs, conf = decode_simcc(simcc_x, simcc_y, self.config.simcc_split_ratio)
        in_size = np.array(self.input_size, np.float32)
        poses = []
        for i, track in enumerate(tracks):
            xy = locs[i] / in_size * scales[i] + centers[i] - scales[i] / 2.0
            keypoints = np.concatenate([xy, conf[i][:, None]], axis=1).astype(np.float32)
            face = np.array(face_pose_from_keypoints(keypoints), np.float32)
            distance = distance_from_depth(frame.depth, track.xyxy, keypoints) if frame.depth is not None else math.nan
            if math.isnan(distance):
                distance = self.config.camera.resized(*frame.size).distance_from_box(track.xyxy)
            poses.append(PersonPose(track.track_id, keypoints, face, np.asarray(track.xyxy, np.float32).copy(), float(distance)))
        return poses
