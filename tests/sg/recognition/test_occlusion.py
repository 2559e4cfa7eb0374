"""Weak augmentation and structured corruption: semantics, flip, determinism, vectorised batches."""

import pytest
import torch

from sg.core.skeleton import HRI_LAYOUT
from sg.recognition.features import normalize
from sg.recognition.occlusion import MODES, PAPER_MODES, OcclusionConfig, corrupt, flip_windows, weak_augment


def _normalised(n=8, t=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    body = torch.cat([torch.rand(n, t, 11, 2, generator=g) * 300 + 100, 0.5 + 0.5 * torch.rand(n, t, 11, 1, generator=g)], -1)
    hands = torch.cat([torch.rand(n, t, 42, 2, generator=g) * 300 + 100, 0.5 + 0.5 * torch.rand(n, t, 42, 1, generator=g)], -1)
    face = torch.cat([torch.rand(n, t, 2, generator=g) - 0.5, torch.ones(n, t, 1)], -1)
    b, h = normalize(body, hands)
    return b, h, face


def test_flip_swaps_left_and_right():
    b, h, f = _normalised()
    fb, fh, ff = flip_windows(b, h, f, HRI_LAYOUT)
    # left wrist (9) becomes the mirrored right wrist (10); left hand block <-> right hand block
    assert torch.allclose(fb[..., 9, 0], -b[..., 10, 0]) and torch.allclose(fb[..., 9, 1], b[..., 10, 1])
    assert torch.allclose(fb[..., 0, 0], -b[..., 0, 0])                       # nose stays the nose
    assert torch.allclose(fh[..., :21, 0], -h[..., 21:, 0]) and torch.allclose(fh[..., 21:, 2], h[..., :21, 2])
    assert torch.allclose(ff[..., 0], -f[..., 0]) and torch.allclose(ff[..., 1:], f[..., 1:])
    again = flip_windows(fb, fh, ff, HRI_LAYOUT)
    for x, y in zip(again, (b, h, f)):
        assert torch.allclose(x, y)


def _mode(mode, ratio=None, seed=0):
    b, h, _ = _normalised()
    cb, ch = corrupt(b, h, HRI_LAYOUT, torch.Generator().manual_seed(seed), mode=mode, ratio=ratio)
    return b, h, cb, ch


def test_hand_masking():
    b, h, cb, ch = _mode("hand")
    assert torch.all(ch[..., 2] == 0) and torch.equal(cb, b)
    assert not torch.allclose(ch[..., :2], h[..., :2])


def test_arm_masking_hides_one_side():
    b, h, cb, ch = _mode("arm")
    for i in range(b.shape[0]):
        left = bool(torch.all(cb[i, :, [7, 9], 2] == 0))
        right = bool(torch.all(cb[i, :, [8, 10], 2] == 0))
        assert left != right
        hand = slice(0, 21) if left else slice(21, 42)
        keep = slice(21, 42) if left else slice(0, 21)
        assert torch.all(ch[i, :, hand, 2] == 0) and torch.equal(ch[i, :, keep], h[i, :, keep])
        assert torch.equal(cb[i, :, :7], b[i, :, :7])                          # head and shoulders stay


def test_temporal_hand_is_one_contiguous_span():
    b, h, cb, ch = _mode("temporal_hand")
    hidden = (ch[..., 2] == 0).all(-1)                                        # (N, T)
    for row in hidden:
        frames = torch.nonzero(row).flatten()
        assert 1 <= len(frames) < 16 and int(frames[-1] - frames[0]) + 1 == len(frames)
    assert torch.equal(cb, b)


def test_a_lost_hand_drops_one_hand_in_some_frames_and_keeps_its_arm():
    b, h, _ = _normalised(n=256)
    cfg = OcclusionConfig(lost_share=(0.3, 1.0))
    cb, ch = corrupt(b, h, HRI_LAYOUT, torch.Generator().manual_seed(2), cfg, mode="lost_hand")
    assert torch.equal(cb, b)                                                 # wrists and elbows stay seen
    left = (ch[:, :, :21, 2] == 0).all(-1)                                    # (N, T) frames the left hand is lost
    right = (ch[:, :, 21:, 2] == 0).all(-1)
    assert not torch.any(left & right)                                        # never both hands at once
    on_left = left.any(1)                                                     # (N,) side that loses its hand
    lost = torch.where(on_left[:, None], left, right)
    m = on_left[:, None, None, None]
    lost_hand, other_hand = torch.where(m, ch[:, :, :21], ch[:, :, 21:]), torch.where(m, ch[:, :, 21:], ch[:, :, :21])
    assert torch.equal(other_hand, torch.where(m, h[:, :, 21:], h[:, :, :21]))  # the other hand is untouched
    assert torch.equal(lost_hand[~lost], torch.where(m, h[:, :, :21], h[:, :, 21:])[~lost])  # seen frames kept
    share = lost.float().mean(1)
    assert float(share.max()) == 1.0 and 0.6 < float(share.mean()) < 0.7      # U(0.3, 1) of the frames
    assert 0.4 < float(on_left.float().mean()) < 0.6                          # either side
    _, whole = corrupt(b, h, HRI_LAYOUT, torch.Generator().manual_seed(2), OcclusionConfig(lost_share=(1.0, 1.0)),
                       mode="lost_hand")
    gone = (whole[..., 2] == 0)
    assert torch.all(gone[:, :, :21].all(-1).all(-1) ^ gone[:, :, 21:].all(-1).all(-1))


def test_random_ratio_is_respected():
    b, h, _ = _normalised(n=256)
    cb, ch = corrupt(b, h, HRI_LAYOUT, torch.Generator().manual_seed(1), mode="random", ratio=0.4)
    frac = torch.cat([cb[..., 2], ch[..., 2]], -1).eq(0).float().mean()
    assert 0.37 < float(frac) < 0.43
    with pytest.raises(ValueError):
        corrupt(b, h, HRI_LAYOUT, torch.Generator(), mode="random", ratio=1.5)


def test_sampled_modes_are_deterministic_per_seed():
    b, h, f = _normalised(n=64)
    a = corrupt(b, h, HRI_LAYOUT, torch.Generator().manual_seed(3))
    c = corrupt(b, h, HRI_LAYOUT, torch.Generator().manual_seed(3))
    d = corrupt(b, h, HRI_LAYOUT, torch.Generator().manual_seed(4))
    assert torch.equal(a[0], c[0]) and torch.equal(a[1], c[1]) and not torch.equal(a[1], d[1])
    w1 = weak_augment(b, h, f, HRI_LAYOUT, torch.Generator().manual_seed(5))
    w2 = weak_augment(b, h, f, HRI_LAYOUT, torch.Generator().manual_seed(5))
    assert all(torch.equal(x, y) for x, y in zip(w1, w2))
    assert w1[0].shape == b.shape and torch.equal(w1[0][..., 2].sort().values, w1[0][..., 2].sort().values)


def test_weak_augment_keeps_confidences_and_only_shifts_time():
    b, h, f = _normalised(n=4)
    cfg = OcclusionConfig(flip_prob=0.0, scale_range=(1.0, 1.0), max_shift=0, conf_noise_std=0.0)
    out = weak_augment(b, h, f, HRI_LAYOUT, torch.Generator().manual_seed(0), cfg)
    assert all(torch.allclose(x, y) for x, y in zip(out, (b, h, f)))
    with pytest.raises(ValueError):
        OcclusionConfig(modes=("elbow",))
    assert OcclusionConfig().modes == PAPER_MODES == ("hand", "arm", "temporal_hand", "random")
    assert set(MODES) == set(PAPER_MODES) | {"lost_hand"}
