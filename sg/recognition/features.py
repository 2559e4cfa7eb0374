"""Confidence-aware skeleton encoding (paper Eq. 1), shared by training and the online recognizer.

Per joint and frame the model sees 9 channels ``[x, y, c, dx, dy, bx, by, dbx, dby]``:
coordinates normalised within the window, the pose estimator's confidence, the causal motion
``p[t] - p[t-1]`` (zero at the first frame, so a streaming window computes exactly what training
computed), the bone ``p[j] - p[parent(j)]`` (zero for roots) and the bone motion.

Normalisation (per tracked-person window): the origin is the confidence-weighted mean of the
body joints over all T frames, the unit is their confidence-weighted RMS distance from that
origin. Hands carry a tiny weight so a window whose body is invisible still gets a sensible
frame, and every joint carries a tinier one so an all-zero-confidence window stays finite.
Coordinates are clipped to +-``coord_clip`` units because low-confidence joints can sit anywhere
in (or outside) the image.

Face feature (yaw, pitch, confidence; Table 7): yaw and pitch are multiplied by the confidence,
so an unseen face reads as (0, 0, 0) = "unknown" rather than noise. The model adds a linear
embedding of it, pooled to the backbone's frame rate, to both streams' tokens before the
cross-attention (see ``sg.recognition.model``).

The pipeline is ``encode = derive_channels(normalize(...))``; training inserts the occlusion
corruption between the two steps, so every derived channel is recomputed after corruption.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from sg.core.skeleton import BodyHandLayout, PartLayout

NUM_CHANNELS = 9
FACE_CHANNELS = 3


@dataclass(frozen=True)
class FeatureConfig:
    """How raw pixel windows become model input."""

    coord_clip: float = 5.0       # normalised units; the body spans roughly [-2, 2]
    min_scale_px: float = 1.0     # floor on the normalisation unit, pixels
    hand_weight: float = 1e-3     # weight of hand joints in the window origin/unit
    floor_weight: float = 1e-6    # weight of every joint, keeps all-invisible windows finite
    face_clip: float = 1.5        # |yaw|, |pitch| clip before confidence gating


def normalize(body: torch.Tensor, hands: torch.Tensor, config: FeatureConfig = FeatureConfig()
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """Map pixel windows (N, T, J, 3) to window-normalised coordinates; confidences pass through."""
    pts = torch.cat([body, hands], dim=2)                                   # (N, T, J, 3)
    jb = body.shape[2]
    w = pts[..., 2].clone()
    w[:, :, jb:] *= config.hand_weight
    w = w + config.floor_weight                                              # (N, T, J)
    wsum = w.sum(dim=(1, 2))                                                 # (N,)
    xy = pts[..., :2]
    center = (w[..., None] * xy).sum(dim=(1, 2)) / wsum[:, None]             # (N, 2)
    d2 = ((xy - center[:, None, None, :]) ** 2).sum(-1)                     # (N, T, J)
    scale = ((w * d2).sum(dim=(1, 2)) / wsum).sqrt().clamp_min(config.min_scale_px)  # (N,)
    xy_n = ((xy - center[:, None, None, :]) / scale[:, None, None, None]).clamp(-config.coord_clip, config.coord_clip)
    out = torch.cat([xy_n, pts[..., 2:3]], dim=-1)
    return out[:, :, :jb], out[:, :, jb:]


def _parent_index(part: PartLayout, device: torch.device) -> torch.Tensor:
    # roots point at themselves so their bone is exactly zero
    return torch.tensor([p if p >= 0 else j for j, p in enumerate(part.parents)], dtype=torch.long, device=device)


def _time_diff(x: torch.Tensor) -> torch.Tensor:
    """Causal difference along T (axis 1), zero at the first frame."""
    d = torch.zeros_like(x)
    d[:, 1:] = x[:, 1:] - x[:, :-1]
    return d


def joint_channels(points: torch.Tensor, part: PartLayout) -> torch.Tensor:
    """(N, T, J, 3) normalised (x, y, c) -> (N, T, J, 9) Eq. 1 channels for one stream."""
    if points.shape[2] != part.num_joints:
        raise ValueError(f"{part.name}: expected {part.num_joints} joints on axis 2, got shape {tuple(points.shape)}")
    xy = points[..., :2]
    bone = xy - xy[:, :, _parent_index(part, points.device)]
    return torch.cat([xy, points[..., 2:3], _time_diff(xy), bone, _time_diff(bone)], dim=-1)


def face_features(face: torch.Tensor, config: FeatureConfig = FeatureConfig()) -> torch.Tensor:
    """(N, T, 3) yaw, pitch, conf -> confidence-gated (yaw*c, pitch*c, c)."""
    c = face[..., 2:3].clamp(0.0, 1.0)
    return torch.cat([face[..., :2].clamp(-config.face_clip, config.face_clip) * c, c], dim=-1)


def derive_channels(body_n: torch.Tensor, hands_n: torch.Tensor, face: torch.Tensor, layout: BodyHandLayout,
                    config: FeatureConfig = FeatureConfig()) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Normalised (possibly corrupted) windows -> model inputs (body (N,T,Jb,9), hands (N,T,42,9), face (N,T,3))."""
    return joint_channels(body_n, layout.body), joint_channels(hands_n, layout.hands), face_features(face, config)


def encode(body: torch.Tensor, hands: torch.Tensor, face: torch.Tensor, layout: BodyHandLayout,
           config: FeatureConfig = FeatureConfig()) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pixel windows -> model inputs; the one encoding used by training, evaluation and online."""
    body_n, hands_n = normalize(body, hands, config)
    return derive_channels(body_n, hands_n, face, layout, config)


def as_tensor(x, device: torch.device | str = "cpu") -> torch.Tensor:
    """A float32 tensor view of a numpy array or tensor."""
    return torch.as_tensor(x, dtype=torch.float32, device=device)
