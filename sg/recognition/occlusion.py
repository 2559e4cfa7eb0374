"""Occlusion-aware training views (paper §3.3) and the evaluation occlusions (Tables 1 and 6).

Everything works on whole batches of *normalised* windows (``sg.recognition.features.normalize`` output:
(N, T, J, 3) x, y, confidence) with a seeded ``torch.Generator``; no Python loop per sample.
After any of these, ``sg.recognition.features.derive_channels`` recomputes motion, bone and bone motion.

Weak augmentation: horizontal flip with left/right swap (and face yaw -> -yaw), isotropic
scale, temporal shift (edge frames repeated) and coordinate noise whose standard deviation is
proportional to (1 - confidence), so unreliable joints jitter more.

Structured corruption: a masked joint gets confidence 0 and coordinates drawn from
N(0, ``noise_std``) in normalised units (the window centre is the origin).
  hand           both hands, all frames
  arm            one side's elbow and wrist plus that hand, all frames
  temporal_hand  both hands over a contiguous span of frames
  random         a fraction of all body and hand joints, each for the whole window
  lost_hand      one hand (either side) lost in a random share of frames while its arm stays seen:
                 what a real whole-body estimator does (MediaPipe Holistic on the rendered people
                 finds an idle hand in 0.58 of the frames it finds the body, docs/sensing.md), and
                 not one of the paper's modes, so it is off by default
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from sg.core.skeleton import LEFT_ELBOW, LEFT_WRIST, RIGHT_ELBOW, RIGHT_WRIST, BodyHandLayout

MODES = ("hand", "arm", "temporal_hand", "random", "lost_hand")
PAPER_MODES = MODES[:4]                        # the paper's four (section 3.3); the training default


@dataclass(frozen=True)
class OcclusionConfig:
    """Weak-augmentation and corruption parameters."""

    flip_prob: float = 0.5
    scale_range: tuple[float, float] = (0.9, 1.1)
    max_shift: int = 2                         # frames
    conf_noise_std: float = 0.02               # normalised units, times (1 - confidence)
    noise_std: float = 0.5                     # coordinates of masked joints ~ N(0, noise_std)
    modes: tuple[str, ...] = PAPER_MODES       # corruption modes sampled uniformly per window
    random_ratio: tuple[float, float] = (0.1, 0.6)   # training range of the random-masking ratio
    temporal_span: tuple[float, float] = (0.25, 0.75)  # fraction of T hidden by temporal_hand
    lost_share: tuple[float, float] = (0.3, 1.0)       # per-window probability that lost_hand drops a frame

    def __post_init__(self) -> None:
        unknown = sorted(set(self.modes) - set(MODES))
        if unknown or not self.modes:
            raise ValueError(f"OcclusionConfig.modes: unknown or empty {list(self.modes)}; choose from {list(MODES)}")


def _uniform(n: int, lo: float, hi: float, gen: torch.Generator, device) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand(n, generator=gen, device=device)


def weak_augment(body: torch.Tensor, hands: torch.Tensor, face: torch.Tensor, layout: BodyHandLayout,
                 gen: torch.Generator, config: OcclusionConfig = OcclusionConfig()
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Flip, scale, temporal shift and confidence-proportional noise for a batch."""
    n, t = body.shape[:2]
    dev = body.device
    flip = torch.rand(n, generator=gen, device=dev) < config.flip_prob
    body, hands, face = flip_windows(body, hands, face, layout, flip)
    scale = _uniform(n, *config.scale_range, gen, dev)[:, None, None, None]
    if config.max_shift > 0:
        shift = torch.randint(-config.max_shift, config.max_shift + 1, (n,), generator=gen, device=dev)
        idx = (torch.arange(t, device=dev)[None, :] - shift[:, None]).clamp(0, t - 1)     # (N, T)
        body = body.gather(1, idx[:, :, None, None].expand_as(body))
        hands = hands.gather(1, idx[:, :, None, None].expand_as(hands))
        face = face.gather(1, idx[:, :, None].expand_as(face))

    def jitter(p: torch.Tensor) -> torch.Tensor:
        noise = torch.randn(p.shape[:-1] + (2,), generator=gen, device=dev) * config.conf_noise_std
        xy = p[..., :2] * scale + noise * (1.0 - p[..., 2:3])
        return torch.cat([xy, p[..., 2:3]], dim=-1)

    return jitter(body), jitter(hands), face


def flip_windows(body: torch.Tensor, hands: torch.Tensor, face: torch.Tensor, layout: BodyHandLayout,
                 which: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Mirror normalised windows (x -> -x, left <-> right, yaw -> -yaw); ``which`` (N,) bool selects windows."""
    dev = body.device
    bperm = torch.as_tensor(layout.body.flip_perm, device=dev)
    hperm = torch.as_tensor(layout.hands.flip_perm, device=dev)
    sign = torch.tensor([-1.0, 1.0, 1.0], device=dev)
    fb = body[:, :, bperm] * sign
    fh = hands[:, :, hperm] * sign
    ff = face * sign
    if which is None:
        return fb, fh, ff
    w = which.to(dev)
    return (torch.where(w[:, None, None, None], fb, body), torch.where(w[:, None, None, None], fh, hands),
            torch.where(w[:, None, None], ff, face))


def _arm_joints(layout: BodyHandLayout) -> tuple[list[int], list[int]]:
    idx = list(layout.body.indices)
    left = [idx.index(j) for j in (LEFT_ELBOW, LEFT_WRIST) if j in idx]
    right = [idx.index(j) for j in (RIGHT_ELBOW, RIGHT_WRIST) if j in idx]
    return left, right


def occlusion_masks(mode: torch.Tensor, n: int, t: int, layout: BodyHandLayout, gen: torch.Generator,
                    ratio: torch.Tensor, span: tuple[float, float], device,
                    lost_share: tuple[float, float] = OcclusionConfig.lost_share) -> tuple[torch.Tensor, torch.Tensor]:
    """Boolean masks body (N,T,Jb) and hands (N,T,42) for per-window mode codes (index into MODES)."""
    jb, jh = layout.body.num_joints, layout.hands.num_joints
    half = jh // 2
    body_m = torch.zeros(n, t, jb, dtype=torch.bool, device=device)
    hand_m = torch.zeros(n, t, jh, dtype=torch.bool, device=device)
    is_hand = mode == MODES.index("hand")
    is_arm = mode == MODES.index("arm")
    is_temp = mode == MODES.index("temporal_hand")
    is_rand = mode == MODES.index("random")
    is_lost = mode == MODES.index("lost_hand")
    # hand: everything in the hand stream
    hand_m |= is_hand[:, None, None]
    # arm: one side (left with probability 0.5)
    left_side = torch.rand(n, generator=gen, device=device) < 0.5
    left_b, right_b = _arm_joints(layout)
    side_body = torch.zeros(n, jb, dtype=torch.bool, device=device)
    side_body[:, left_b] = left_side[:, None]
    side_body[:, right_b] = ~left_side[:, None]
    side_hand = torch.zeros(n, jh, dtype=torch.bool, device=device)
    side_hand[:, :half] = left_side[:, None]
    side_hand[:, half:] = ~left_side[:, None]
    body_m |= (is_arm[:, None] & side_body)[:, None, :]
    hand_m |= (is_arm[:, None] & side_hand)[:, None, :]
    # temporal_hand: both hands over a contiguous span
    length = (_uniform(n, *span, gen, device) * t).round().clamp(1, t).long()
    start = (torch.rand(n, generator=gen, device=device) * (t - length + 1).float()).floor().long()
    frames = torch.arange(t, device=device)[None, :]
    in_span = (frames >= start[:, None]) & (frames < (start + length)[:, None])        # (N, T)
    hand_m |= (is_temp[:, None] & in_span)[:, :, None]
    # random: each joint of the window hidden with probability ratio (whole window)
    rb = torch.rand(n, jb, generator=gen, device=device) < ratio[:, None]
    rh = torch.rand(n, jh, generator=gen, device=device) < ratio[:, None]
    body_m |= (is_rand[:, None] & rb)[:, None, :]
    hand_m |= (is_rand[:, None] & rh)[:, None, :]
    # lost_hand: a side drawn apart from arm's, its hand dropped frame by frame at a per-window rate;
    # drawn only when used, so that the paper's modes keep the random stream they always had
    if not bool(is_lost.any()):
        return body_m, hand_m
    lost_left = torch.rand(n, generator=gen, device=device) < 0.5
    lost_side = torch.zeros(n, jh, dtype=torch.bool, device=device)
    lost_side[:, :half] = lost_left[:, None]
    lost_side[:, half:] = ~lost_left[:, None]
    share = _uniform(n, *lost_share, gen, device)
    dropped = torch.rand(n, t, generator=gen, device=device) < share[:, None]          # (N, T)
    hand_m |= (is_lost[:, None] & dropped)[:, :, None] & lost_side[:, None, :]
    return body_m, hand_m


def apply_masks(points: torch.Tensor, mask: torch.Tensor, gen: torch.Generator, noise_std: float) -> torch.Tensor:
    """Masked joints of (N, T, J, 3) get confidence 0 and N(0, noise_std) coordinates."""
    noise = torch.randn(points.shape[:-1] + (2,), generator=gen, device=points.device) * noise_std
    masked = torch.cat([noise, torch.zeros_like(points[..., 2:3])], dim=-1)
    return torch.where(mask[..., None], masked, points)


def corrupt(body: torch.Tensor, hands: torch.Tensor, layout: BodyHandLayout, gen: torch.Generator,
            config: OcclusionConfig = OcclusionConfig(), mode: str | None = None, ratio: float | None = None
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """Structured corruption of a batch; ``mode=None`` samples one of ``config.modes`` per window.

    ``ratio`` fixes the random-masking fraction (evaluation R10-R40, R60); otherwise it is drawn
    from ``config.random_ratio`` per window.
    """
    n, t = body.shape[:2]
    dev = body.device
    if mode is None:
        choices = torch.tensor([MODES.index(m) for m in config.modes], device=dev)
        codes = choices[torch.randint(len(choices), (n,), generator=gen, device=dev)]
    else:
        if mode not in MODES:
            raise ValueError(f"corrupt: unknown mode {mode!r}; choose from {list(MODES)}")
        codes = torch.full((n,), MODES.index(mode), device=dev)
    if ratio is None:
        r = _uniform(n, *config.random_ratio, gen, dev)
    else:
        if not 0.0 <= ratio <= 1.0:
            raise ValueError(f"corrupt: ratio must lie in [0, 1], got {ratio}")
        r = torch.full((n,), float(ratio), device=dev)
    body_m, hand_m = occlusion_masks(codes, n, t, layout, gen, r, config.temporal_span, dev, config.lost_share)
    return apply_masks(body, body_m, gen, config.noise_std), apply_masks(hands, hand_m, gen, config.noise_std)
