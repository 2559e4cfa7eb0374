"""Time-signal helpers for motion authoring: easing, envelopes and smooth seeded noise."""

from __future__ import annotations

import numpy as np


def smoothstep(x: np.ndarray) -> np.ndarray:
    """Quintic ease 0 -> 1 on [0, 1] with zero velocity and acceleration at both ends."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def ramp(t: np.ndarray, start: float, end: float) -> np.ndarray:
    """0 before ``start``, 1 after ``end``, eased in between."""
    if end <= start:
        return (t >= start).astype(np.float64)
    return smoothstep((t - start) / (end - start))


def envelope(t: np.ndarray, rise: tuple[float, float], fall: tuple[float, float]) -> np.ndarray:
    """Eased 0 -> 1 over ``rise`` and back to 0 over ``fall`` (each a (start, end) in seconds)."""
    return ramp(t, *rise) * (1.0 - ramp(t, *fall))


def bump(progress: np.ndarray) -> np.ndarray:
    """A 0 -> 1 -> 0 hump peaking when an eased progress signal is half way."""
    return 4.0 * progress * (1.0 - progress)


def smooth_noise(rng: np.random.Generator, t: np.ndarray, max_hz: float, components: int = 5) -> np.ndarray:
    """Band-limited noise of unit standard deviation: a sum of sinusoids with seeded frequencies and phases."""
    freqs = rng.uniform(0.25, 1.0, components) * max_hz
    phases = rng.uniform(0.0, 2.0 * np.pi, components)
    weights = rng.uniform(0.5, 1.0, components)
    signal = np.sum(weights[:, None] * np.sin(2.0 * np.pi * freqs[:, None] * t[None, :] + phases[:, None]), axis=0)
    return signal / np.sqrt(0.5 * np.sum(weights ** 2))


def oscillation(t: np.ndarray, start: float, hz: float, cycles: float, phase: float = 0.0) -> np.ndarray:
    """sin(2 pi hz (t - start) + phase) inside [start, start + cycles / hz], tapered to 0 at both ends."""
    end = start + cycles / hz
    inside = (t >= start) & (t <= end)
    taper = np.clip(np.minimum(t - start, end - t) * hz * 2.0, 0.0, 1.0)
    return np.where(inside, np.sin(2.0 * np.pi * hz * (t - start) + phase) * taper, 0.0)
