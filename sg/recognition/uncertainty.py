"""Deployment uncertainty score (paper Eq. 3); selects segments for mining, never commands behaviour.

u = alpha * H(p)/log K + beta * D/(1 + D) + gamma * (1 - mean confidence), where p is the fused
softmax, D the symmetric KL between the body and hand auxiliary softmaxes, and the mean
confidence is over every body and hand joint of the window. With alpha + beta + gamma = 1 and
each term in [0, 1], u lies in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_EPS = 1e-12


@dataclass(frozen=True)
class UncertaintyWeights:
    """Eq. 3 weights (Table 7)."""

    alpha: float = 0.5   # normalised entropy of the fused prediction
    beta: float = 0.3    # body-hand disagreement
    gamma: float = 0.2   # 1 - mean skeleton confidence

    def __post_init__(self) -> None:
        w = (self.alpha, self.beta, self.gamma)
        if min(w) < 0 or abs(sum(w) - 1.0) > 1e-6:
            raise ValueError(f"UncertaintyWeights: alpha, beta, gamma must be >= 0 and sum to 1, got {w}")


def _kl(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    p = np.clip(p, _EPS, 1.0)
    q = np.clip(q, _EPS, 1.0)
    return np.sum(p * (np.log(p) - np.log(q)), axis=-1)


def uncertainty_terms(fused: np.ndarray, body: np.ndarray, hand: np.ndarray, mean_conf: np.ndarray) -> np.ndarray:
    """(N, K) probabilities x3 and (N,) mean confidence -> (N, 3) terms (H/log K, D/(1+D), 1 - c)."""
    fused, body, hand = (np.asarray(a, np.float64) for a in (fused, body, hand))
    k = fused.shape[-1]
    if k < 2:
        raise ValueError(f"uncertainty: need at least 2 classes, got {k}")
    p = np.clip(fused, _EPS, 1.0)
    entropy = np.clip(-np.sum(p * np.log(p), axis=-1) / np.log(k), 0.0, 1.0)
    d_sym = np.maximum(0.5 * (_kl(body, hand) + _kl(hand, body)), 0.0)
    disagreement = d_sym / (1.0 + d_sym)
    low_conf = 1.0 - np.clip(np.asarray(mean_conf, np.float64), 0.0, 1.0)
    return np.stack([entropy, disagreement, low_conf], axis=-1)


def uncertainty(fused: np.ndarray, body: np.ndarray, hand: np.ndarray, mean_conf: np.ndarray,
                weights: UncertaintyWeights = UncertaintyWeights()) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 3 for a batch: returns u (N,) in [0, 1] and its (N, 3) unweighted terms."""
    terms = uncertainty_terms(fused, body, hand, mean_conf)
    u = terms @ np.array([weights.alpha, weights.beta, weights.gamma])
    return np.clip(u, 0.0, 1.0), terms
