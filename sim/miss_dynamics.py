"""How long a pose estimator loses a hand: the statistics of its misses over a clip, and their fit.

Holistic's hand misses come in two kinds, and its people in two kinds too. On the calibration's
MediaPipe frames, half the runs of misses inside a clip last one frame (a flicker) and the rest last
for many (a loss, ending about 7.5% of frames); and a hand is found in every frame of most clips
but lost for most of others, more than a rate that depends on the pose alone gives. A two-state
chain with the measured recovery fills the middle instead: clips found in half their frames.

``sim.sensors`` samples the model: ``person_rate`` moves each person's rates by a probit offset
drawn once a trial (spread ``person_sigma``, the two hands sharing ``person_shared`` of it), and
``detection_step`` runs the three-state chain (found, flicker, lost) whose stationary rate is that
rate. ``fit_miss_dynamics`` chooses the four numbers by simulation on a grid (the method of
simulated moments, with the same random numbers for every candidate): the sum of the L1 distances
of the clip histogram and of the miss-run lengths, plus the gap in the left-right correlation.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from sim.sensors import FOUND, NOT_STARTED, detection_step, person_rate

CLIP_RATE_EDGES = (0.1, 0.5, 0.9, 1.0)   # a clip's found fraction of one hand: < 0.1, 0.1-0.5, 0.5-0.9, 0.9-1, all
RUN_EDGES = (1, 2, 3, 4, 8, 16)          # lengths of ended miss runs: 1, 2, 3, 4-7, 8-15, 16 or more frames
MIN_FRAMES = 16                          # a (clip, hand) counts when the hand is in view this often
MISS_GRID = {"person_sigma": (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0),
             "flicker_share": (0.0, 0.2, 0.35, 0.5, 0.65, 0.8),
             "recovery": (0.02, 0.035, 0.05, 0.075, 0.1, 0.15, 0.25, 0.4, 0.6, 1.0),
             "person_shared": (0.0, 0.5, 1.0)}
MISS_REPS = 4                            # simulated copies of the clips per candidate


@dataclass(frozen=True)
class HandSeries:
    """Per (clip, hand): the fitted rate and the observed found flag each frame, and which frames are compared."""

    rate: np.ndarray    # (n, T) detection rate the fit gives each frame (out of frame: its out-of-frame rate)
    found: np.ndarray   # (n, T) bool, as the estimator reported it
    mask: np.ndarray    # (n, T) bool: the hand at least half in frame and the body found (frames past a clip's end off)
    clip: np.ndarray    # (n,) clip index, shared by the clip's two hands


def series_from_pairs(pairs: dict, in_view: dict[int, np.ndarray], rates: dict[int, np.ndarray] | None = None
                      ) -> HandSeries:
    """Cut pairs (sorted by clip, then frame) into per-(clip, hand) series; ``in_view`` (and ``rates``, else 0) per
    row of the pairs' ``found``."""
    clips, start, count = np.unique(pairs["clip"], return_index=True, return_counts=True)
    t = int(count.max())
    out = {k: [] for k in ("rate", "found", "mask", "clip")}
    for row in sorted(in_view):
        ok = in_view[row] & pairs["found"][:, 0]
        rate = np.zeros(len(ok)) if rates is None else rates[row]
        for c, s, n in zip(clips, start, count):
            pad = (0, t - n)
            out["rate"].append(np.pad(rate[s:s + n], pad))
            out["found"].append(np.pad(pairs["found"][s:s + n, row], pad))
            out["mask"].append(np.pad(ok[s:s + n], pad))
            out["clip"].append(c)
    return HandSeries(*(np.asarray(out[k]) for k in ("rate", "found", "mask")), np.asarray(out["clip"]))


def miss_statistics(found: np.ndarray, mask: np.ndarray, clip: np.ndarray) -> dict:
    """Clip histogram, miss runs per counted series and left-right correlation of found flags on ``mask`` (n, T).

    ``found`` is (n, T), or (C, n, T) for C simulated candidates at once (each statistic then gains a leading C).
    Only series with at least MIN_FRAMES compared frames count. ``runs``: per series, ended runs of misses by
    RUN_EDGES bin, then runs still going at the last frame. ``left_right``: correlation over clips of the two hands'
    found fractions (series of one clip are its hands), NaN when too few clips have both or one never varies.
    """
    single = found.ndim == 2
    f = found[None] if single else found
    n, t = mask.shape
    counted = mask.sum(1) >= MIN_FRAMES
    m = max(int(counted.sum()), 1)
    order = np.argsort(~mask, axis=1, kind="stable")        # each row's compared frames first, in time order
    y = f[:, np.arange(n)[:, None], order]
    valid = np.arange(t)[None] < mask.sum(1)[:, None]
    frac = (y & valid).sum(2) / np.maximum(valid.sum(1), 1)   # (C, n)
    b = np.searchsorted(CLIP_RATE_EDGES, frac[:, counted], side="right")
    hist = (b[..., None] == np.arange(len(CLIP_RATE_EDGES) + 1)).sum(1) / m
    miss = ~y & (valid & counted[:, None])[None]
    length = np.zeros(miss.shape[:2], np.int64)
    runs = np.zeros((len(f), len(RUN_EDGES) + 1))
    for k in range(t):
        length = np.where(miss[:, :, k], length + 1, 0)
        if k + 1 < t:
            ended = miss[:, :, k] & valid[None, :, k + 1] & ~miss[:, :, k + 1]
            still = miss[:, :, k] & ~valid[None, :, k + 1]
        else:
            ended, still = np.zeros_like(miss[:, :, k]), miss[:, :, k]
        bins = np.searchsorted(RUN_EDGES, length, side="right") - 1
        runs[:, :-1] += (ended[..., None] & (bins[..., None] == np.arange(len(RUN_EDGES)))).sum(1)
        runs[:, -1] += still.sum(1)
    runs /= m
    idx = np.flatnonzero(counted)
    by_clip = np.argsort(clip[idx], kind="stable")
    _, first, size = np.unique(clip[idx][by_clip], return_index=True, return_counts=True)
    a, c = idx[by_clip][first[size == 2]], idx[by_clip][first[size == 2] + 1]   # clips whose two hands both count
    lr = np.full(len(f), np.nan)
    if len(a) > 2:
        xa, xc = frac[:, a] - frac[:, a].mean(1, keepdims=True), frac[:, c] - frac[:, c].mean(1, keepdims=True)
        den = np.sqrt((xa ** 2).sum(1) * (xc ** 2).sum(1))
        lr = np.where(den > 0, (xa * xc).sum(1) / np.where(den > 0, den, 1.0), np.nan)
    out = {"clip_histogram": hist, "runs": runs, "left_right": lr}
    if single:
        out = {k: v[0] for k, v in out.items()}
        out["left_right"] = float(out["left_right"])
    return {**out, "series": int(counted.sum())}


def distance(a: dict, b: dict) -> np.ndarray | float:
    """The fit's objective between observed and simulated ``miss_statistics`` (b may carry a leading candidate axis):
    L1 of the histograms and of the runs, plus the gap in the left-right correlation (0 where either is NaN)."""
    gap = np.nan_to_num(np.abs(np.asarray(b["left_right"]) - a["left_right"]))
    return np.abs(b["clip_histogram"] - a["clip_histogram"]).sum(-1) + np.abs(b["runs"] - a["runs"]).sum(-1) + gap


def simulate(series: HandSeries, params: dict, draws: dict) -> np.ndarray:
    """(C, reps * n, T) found flags of the model on the series' rates from fixed ``draws``, for C candidates: each
    entry of ``params`` is a (C,) array (or a number, C = 1)."""
    reps = draws["u"].shape[0]
    p = {k: np.atleast_1d(np.asarray(v, np.float64))[:, None] for k, v in params.items()}
    rate = np.tile(series.rate, (reps, 1))
    z = (np.sqrt(p["person_shared"]) * draws["clip"][:, series.clip].ravel()[None]
         + np.sqrt(1 - p["person_shared"]) * draws["own"].ravel()[None])
    u = draws["u"].reshape(len(rate), -1)
    state = np.full(z.shape, NOT_STARTED, np.int8)
    found = np.empty(z.shape + (rate.shape[1],), bool)
    for k in range(rate.shape[1]):
        q = person_rate(rate[None, :, k], z, p["person_sigma"])
        state = detection_step(q, state, u[None, :, k], p["flicker_share"], p["recovery"])
        found[:, :, k] = state == FOUND
    return found


def fit_miss_dynamics(series: HandSeries, seed: int = 0, grid: dict | None = None, chunk: int = 96) -> dict:
    """The point of ``grid`` (default MISS_GRID) whose simulated statistics are nearest the observed ones
    (``distance``), the whole grid searched, ``chunk`` candidates simulated at once."""
    grid = MISS_GRID if grid is None else grid
    rng = np.random.default_rng([seed, 17])
    n, t = series.rate.shape
    draws = {"clip": rng.normal(size=(MISS_REPS, int(series.clip.max()) + 1 if n else 1)),
             "own": rng.normal(size=(MISS_REPS, n)), "u": rng.random((MISS_REPS, n, t))}
    observed = miss_statistics(series.found, series.mask, series.clip)
    mask = np.tile(series.mask, (MISS_REPS, 1))
    clip = (np.arange(MISS_REPS)[:, None] * (series.clip.max() + 1) + series.clip[None]).ravel()
    points = np.array(list(itertools.product(*grid.values())))
    best = (np.inf, None, None)
    for s0 in range(0, len(points), chunk):
        block = points[s0:s0 + chunk]
        stats = miss_statistics(simulate(series, dict(zip(grid, block.T)), draws), mask, clip)
        d = distance(observed, stats)
        k = int(np.argmin(d))
        if d[k] < best[0] - 1e-12:
            best = (float(d[k]), dict(zip(grid, map(float, block[k]))), {key: v[k] for key, v in stats.items()
                                                                          if key != "series"})
    d, params, stats = best
    as_list = lambda s: {k: (np.round(v, 4).tolist() if isinstance(v, np.ndarray) else v if isinstance(v, int)  # noqa: E731
                             else None if not np.isfinite(v) else round(float(v), 4)) for k, v in s.items()}
    return {**params, "objective": round(d, 4), "observed": as_list(observed), "fitted": as_list(stats)}
