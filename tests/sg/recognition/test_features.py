"""Eq. 1 encoding: channel layout, causal motion, bones, normalisation invariance, recomputation."""

import numpy as np
import torch

from sg.core.skeleton import HRI_LAYOUT
from sg.recognition.features import derive_channels, encode, face_features, joint_channels, normalize
from sg.recognition.occlusion import apply_masks


def _windows(n=3, t=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    body = torch.cat([torch.rand(n, t, 11, 2, generator=g) * 300 + 100, torch.rand(n, t, 11, 1, generator=g)], -1)
    hands = torch.cat([torch.rand(n, t, 42, 2, generator=g) * 300 + 100, torch.rand(n, t, 42, 1, generator=g)], -1)
    face = torch.cat([torch.rand(n, t, 2, generator=g) * 2 - 1, torch.rand(n, t, 1, generator=g)], -1)
    return body, hands, face


def test_shapes_and_channel_meaning():
    body, hands, face = _windows()
    fb, fh, ff = encode(body, hands, face, HRI_LAYOUT)
    assert fb.shape == (3, 16, 11, 9) and fh.shape == (3, 16, 42, 9) and ff.shape == (3, 16, 3)
    bn, hn = normalize(body, hands)
    assert torch.allclose(fb[..., :3], bn)                                   # x, y, c
    assert torch.all(fb[:, 0, :, 3:5] == 0) and torch.all(fb[:, 0, :, 7:9] == 0)   # motion zero at frame 0
    assert torch.allclose(fb[:, 5, :, 3:5], bn[:, 5, :, :2] - bn[:, 4, :, :2])
    parents = HRI_LAYOUT.body.parents
    for j, p in enumerate(parents):
        expect = torch.zeros_like(bn[..., j, :2]) if p < 0 else bn[..., j, :2] - bn[..., p, :2]
        assert torch.allclose(fb[..., j, 5:7], expect, atol=1e-6)
    # hand roots (both wrists) have zero bones
    assert torch.all(fh[..., [0, 21], 5:9] == 0)
    assert torch.allclose(fb[:, 3, :, 7:9], fb[:, 3, :, 5:7] - fb[:, 2, :, 5:7], atol=1e-6)


def test_normalisation_is_translation_and_scale_invariant():
    body, hands, face = _windows()
    moved = [torch.cat([p[..., :2] * 1.7 + torch.tensor([40.0, -25.0]), p[..., 2:]], -1) for p in (body, hands)]
    a = encode(body, hands, face, HRI_LAYOUT)
    b = encode(moved[0], moved[1], face, HRI_LAYOUT)
    for x, y in zip(a, b):
        assert torch.allclose(x, y, atol=1e-4)


def test_invisible_window_stays_finite_and_face_is_gated():
    body, hands, face = _windows()
    body[..., 2] = 0
    hands[..., 2] = 0
    face[..., 2] = 0
    out = encode(body, hands, face, HRI_LAYOUT)
    assert all(torch.isfinite(x).all() for x in out)
    assert torch.all(face_features(face) == 0)


def test_channels_recomputed_after_masking():
    body, hands, face = _windows(n=1)
    bn, hn = normalize(body, hands)
    mask = torch.zeros(1, 16, 11, dtype=torch.bool)
    elbow = 7                           # left elbow: parent shoulder 5, child wrist 9
    mask[:, :, elbow] = True
    masked = apply_masks(bn, mask, torch.Generator().manual_seed(0), 0.5)
    before, _, _ = derive_channels(bn, hn, face, HRI_LAYOUT)
    after, _, _ = derive_channels(masked, hn, face, HRI_LAYOUT)
    assert torch.all(after[..., elbow, 2] == 0)
    assert torch.allclose(after[..., elbow, 5:7], masked[..., elbow, :2] - masked[..., 5, :2])
    assert torch.allclose(after[..., 9, 5:7], masked[..., 9, :2] - masked[..., elbow, :2])      # child bone follows
    assert not torch.allclose(after[..., elbow, 5:7], before[..., elbow, 5:7])
    untouched = [j for j in range(11) if j not in (elbow, 9)]
    assert torch.allclose(after[..., untouched, :], before[..., untouched, :])


def test_joint_channels_rejects_wrong_joint_count():
    import pytest

    with pytest.raises(ValueError, match="body11"):
        joint_channels(torch.zeros(1, 16, 12, 3), HRI_LAYOUT.body)
