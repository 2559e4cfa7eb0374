"""Recognizer benchmarks (``python -m sg.bench``) and the constructed gesture dataset they use.

Measures, on this machine: inference latency of the ``paper`` model for one window and for 3
tracks batched, side by side for eager float32, eager bf16 autocast, TorchScript, torch.compile
and ONNX Runtime; and training throughput in windows per second with the clean + corrupted
views (the occlusion_aug objective), float32 and bf16.

``synthetic_dataset`` builds a learnable window dataset in pixel space: each class is a
distinct right-arm trajectory (visible to the body stream) together with a distinct hand shape
and orientation (visible to the hand stream), with per-subject size, position, tempo and
noise. Tests use it to check learning, the shuffled-label control and occlusion robustness.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from sg.skeleton import HRI_LAYOUT, BodyHandLayout
from sg.windows import WindowDataset, slice_windows

# Upper-body template (units of about a head height; x right, y down), COCO 0..10 order.
_BODY11 = np.array([
    [0.0, -1.6], [0.1, -1.7], [-0.1, -1.7], [0.2, -1.65], [-0.2, -1.65],
    [0.5, -1.2], [-0.5, -1.2], [0.6, -0.6], [-0.6, -0.6], [0.6, 0.0], [-0.6, 0.0],
], np.float32)
# Hand template relative to the wrist: 5 fingers of 4 joints fanning out from the palm.
_FINGER_ANGLES = np.linspace(-0.9, 0.9, 5)


def _hand(wrist: np.ndarray, angle: np.ndarray, spread: float, curl: np.ndarray, size: float) -> np.ndarray:
    """(F, 2) wrist, (F,) orientation -> (F, 21, 2) hand joints."""
    f = wrist.shape[0]
    pts = np.zeros((f, 21, 2), np.float32)
    pts[:, 0] = wrist
    for k, a0 in enumerate(_FINGER_ANGLES):
        a = angle + spread * a0
        for s in range(4):
            reach = size * (0.25 + 0.12 * s) * (1.0 - curl[k] * s / 4.0)
            pts[:, 1 + 4 * k + s] = wrist + reach * np.stack([np.sin(a), -np.cos(a)], -1)
    return pts


def synthetic_dataset(num_classes: int = 5, subjects: int = 4, clips_per_class: int = 4, frames: int = 40,
                      seed: int = 0, layout: BodyHandLayout = HRI_LAYOUT, image_size: tuple[int, int] = (640, 480),
                      classes: tuple[str, ...] | None = None, stride: int = 8) -> WindowDataset:
    """A constructed, learnable window dataset (see the module docstring)."""
    if layout.body.num_joints != 11:
        raise ValueError("synthetic_dataset builds the 11-joint HRI body only")
    rng = np.random.default_rng(seed)
    classes = classes or tuple(f"class_{k}" for k in range(num_classes))
    if len(classes) != num_classes:
        raise ValueError(f"synthetic_dataset: {len(classes)} names for {num_classes} classes")
    cls_dir = np.pi * np.arange(num_classes) / num_classes              # arm motion direction
    cls_freq = 1.0 + (np.arange(num_classes) % 2)                         # cycles per window-ish
    cls_hand_angle = np.linspace(-1.2, 1.2, num_classes)                  # hand orientation
    cls_curl = rng.uniform(0.0, 0.9, (num_classes, 5))                    # finger curl pattern
    out = {k: [] for k in ("body", "hands", "face", "label", "subject", "clip")}
    w, h = image_size
    for s in range(subjects):
        size = rng.uniform(45, 75)
        tempo = rng.uniform(0.8, 1.25)
        for k in range(num_classes):
            for c in range(clips_per_class):
                cx, cy = rng.uniform(0.3 * w, 0.7 * w), rng.uniform(0.45 * h, 0.6 * h)
                t = np.arange(frames) / 15.0 * tempo
                phase = rng.uniform(0, 2 * np.pi)
                body = np.repeat(_BODY11[None], frames, 0) + rng.normal(0, 0.02, (frames, 11, 2))
                swing = 0.5 * np.sin(2 * np.pi * cls_freq[k] * t + phase)
                d = np.array([np.cos(cls_dir[k]), np.sin(cls_dir[k])])
                body[:, 9] = [0.9, -0.9] + swing[:, None] * d          # left wrist (subject's left, image right)
                body[:, 7] = (body[:, 5] + body[:, 9]) / 2 + [0.15, 0.1]
                ang = cls_hand_angle[k] + 0.2 * swing
                left = _hand(body[:, 9], ang, 0.5, cls_curl[k], 0.6)
                right = _hand(body[:, 10], np.full(frames, np.pi), 0.4, np.full(5, 0.5), 0.6)
                hands = np.concatenate([left, right], 1) + rng.normal(0, 0.01, (frames, 42, 2))
                to_px = lambda p: p * size + [cx, cy]  # noqa: E731
                conf_b = rng.uniform(0.7, 1.0, (frames, 11, 1))
                conf_h = rng.uniform(0.5, 1.0, (frames, 42, 1))
                b = np.concatenate([to_px(body), conf_b], -1)
                hh = np.concatenate([to_px(hands), conf_h], -1)
                face = np.concatenate([rng.normal(0, 0.1, (frames, 2)), np.full((frames, 1), 0.9)], -1)
                wb, wh, wf = slice_windows(b, hh, face, 16, stride)
                out["body"].append(wb)
                out["hands"].append(wh)
                out["face"].append(wf)
                out["label"].append(np.full(len(wb), k))
                out["subject"].append(np.full(len(wb), f"s{s:02d}"))
                out["clip"].append(np.full(len(wb), f"s{s:02d}_{classes[k]}_{c}"))
    cat = {k: np.concatenate(v) for k, v in out.items()}
    cat["body"][..., 2] = np.clip(cat["body"][..., 2], 0, 1)
    return WindowDataset(cat["body"], cat["hands"], cat["face"], cat["label"], cat["subject"], cat["clip"], classes,
                         image_size, {"source": "sg.bench.synthetic_dataset", "seed": seed})
