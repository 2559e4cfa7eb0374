"""``sg-calibrate-sensor``: fit the fast ``rendered`` sensor's noise to the pixel sensor (MediaPipe Holistic on mesh people).

    python -m sim.calibrate --out runs/calibrate-<time>     # 3-4 minutes on the shared 2-core CPU
    python -m sim.calibrate --validate assets/sensors/fitted_mediapipe.json --seed 1   # held-out placements, no refit

1. Record pairs: lab-pool participants on mesh avatars (``WorldConfig(avatar="mesh")``) perform
   every gesture at random distance (1.5-4 m), bearing, facing and light; each frame gives
   the projected true keypoints, the pixel sensor's estimate and confidence, and which parts it found.
2. Fit per part (body, feet, face, hands; ``fit_pairs``), documented in docs/sensing.md ("Fitting
   the rendered sensor"):
   - detection: P(found | part in frame, d) per 0.5 m distance bin (for parts other than the body, among
     frames whose body was found), the rate when the part is out of frame, the per-frame loss hazard
     P(missed | found a frame before) and recovery P(found | missed a frame before); the sampler is a
     chain with the binned rate as its stationary rate; for hands, one-frame flickers, how long a loss lasts and
     a person's trial-long offset of the rate are fitted by simulation (``sim.miss_dynamics``); the rate is also
     scaled per bin of the wrist's height on the torso (``sim.sensors.wrist_height``; ``HEIGHT_EDGES``), of how
     far the torso is turned from the camera (``PersonObservation.facing``; ``FACING_EDGES``) and of how large the
     hand looks (``sim.sensors.hand_span``; ``SPAN_EDGES``), the three factors fitted jointly (``fit_factors``);
   - 2-D error: scale(d) * (point_bias + each axis Student-t(dof)), scale(d) = exp(c0 + c1 log(d / 2.5 m)), by
     maximum likelihood; point_bias is each point's median offset in units of the scale (MediaPipe's joints sit
     elsewhere than COCO's); swapped hands are left out and counted in the hand swap rate;
   - temporal correlation: the AR(1) coefficient at 30 fps of the error's normal scores (a Gaussian copula);
   - joint structure: the share of those scores that a part's points have in common in a frame (``shared``:
     a hand or a face is misplaced as a whole more than point by point);
   - confidence: mean and spread per error bin (quantile bins of the error in pixels).
3. Validate: the same placements through ``rendered`` with the fitted model (``PoseNoiseConfig.from_fit``);
   two-sample KS of the per-part 2-D error and detection rate against distance, into report.json,
   report.md and PNGs.

The fit is written to ``--fit`` (default ``assets/sensors/fitted_mediapipe.json``), atomically;
``sim.sensors.load_fit`` reads and validates it.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Sequence

import numpy as np

from sg.core import skeleton as sk
from sg.core.types import ALL_CLASSES
from sim.miss_dynamics import fit_miss_dynamics, miss_statistics, series_from_pairs
from sim.sensors import (DEFAULT_FIT_PATH, FIT_FORMAT, FIT_PARTS, REFERENCE_DISTANCE, SensorError, detection_rate,
                         hand_span, validate_fit, wrist_height)

GESTURES = ALL_CLASSES            # every gesture: a hand at the face (phone, scratch, salute) is missed more often
DISTANCES = (1.5, 4.0)             # metres, drawn uniformly
BEARING = 0.3                      # +- rad, inside the head camera's 55-degree view at 1.5 m
FACING = 0.6                       # +- rad the person turns from the robot
LIGHTS = (0.6, 1.0, 1.4)           # WorldConfig.light_scale levels, one world each
MAX_FIT_SAMPLES = 60_000           # error components per part fed to the t fit (a seeded subsample)
CONF_BINS = 8
DIST_BINS = (1.5, 2.0, 2.5, 3.0, 3.5, 4.01)   # metres: detection is fitted and reported per bin
# Hands: detection is also fitted per bin of wrist_height (0 shoulder, 1 hip): raised, upper torso, in front of the
# mid-torso (a phone held in both hands: Holistic misses such hands most), lower.
HEIGHT_EDGES = (0.0, 0.5, 0.8)
# Hands, also per bin of |facing| (rad): Holistic finds hands less often the further the torso is turned away.
FACING_EDGES = (0.2, 0.4)
# Hands, also per bin of hand_span (the hand's box over the torso's length; edges near the quintiles of the lab
# pool's frames): Holistic misses a hand it sees edge-on, curled or foreshortened (0.55 found in the smallest fifth,
# 0.99 in the largest), in every gesture, and the height and facing do not account for it.
SPAN_EDGES = (0.33, 0.35, 0.375, 0.41)
FACTOR_PSEUDO_FRAMES = 5          # each bin of a factor is shrunk toward no effect by this many frames at it
FACTOR_ITERATIONS = 200           # most backfitting sweeps of fit_factors (they stop once nothing moves 1e-6)
# Rows of ``found``: a frame's five parts, the two hands kept apart (the fit pools them as "hands").
FOUND_ROWS = ("body", "feet", "face", "left_hand", "right_hand")
_ROW_SLICES = {"body": sk.BODY, "feet": sk.FEET, "face": sk.FACE, "left_hand": sk.LEFT_HAND, "right_hand": sk.RIGHT_HAND}
_ROW_PART = {"body": "body", "feet": "feet", "face": "face", "left_hand": "hands", "right_hand": "hands"}


class CalibrationError(ValueError):
    """A calibration setting or a pairs file is invalid."""


# --- placements and recording --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Placement:
    """One clip: who performs what, where, under which light, from which time of the take."""

    participant: int
    gesture: str
    distance: float
    bearing: float
    facing: float
    light: float
    start_s: float
    seed: int


def make_placements(participants: int, per_gesture: int, seed: int = 0,
                    gestures: Sequence[str] = GESTURES) -> list[Placement]:
    """Seeded placements: each participant x gesture ``per_gesture`` times at random distance, bearing, facing and light."""
    rng = np.random.default_rng(seed)
    out = []
    for p in range(participants):
        for g in gestures:
            for _ in range(per_gesture):
                out.append(Placement(p, g, float(rng.uniform(*DISTANCES)), float(rng.uniform(-BEARING, BEARING)),
                                     float(rng.uniform(-FACING, FACING)), float(rng.choice(LIGHTS)),
                                     float(rng.uniform(0.0, 1.0)), int(rng.integers(2**31))))
    return out


def found_parts(conf: np.ndarray) -> np.ndarray:
    """(5,) bool per ``FOUND_ROWS``: body when any body point has confidence, other parts when all their points do."""
    return np.array([bool(np.any(conf[sk.BODY] > 0))] +
                    [bool(np.all(conf[_ROW_SLICES[r]] > 0)) for r in FOUND_ROWS[1:]])


def record(placements: Sequence[Placement], frames: int, sensing: str = "pixels", noise=None,
           participants: int | None = None, progress=None) -> dict[str, np.ndarray]:
    """Per frame: projected truth, estimate, confidence and found parts of one mesh person per placement.

    ``sensing`` is "pixels" (MediaPipe on the rendered RGB) or "rendered" with ``noise`` (a
    ``PoseNoiseConfig``); the placements, takes and seeds are the same, so the truth is too.
    ``start_s`` is the fraction of the take skipped (unsensed) before the clip's frames.
    """
    from sim.motion.gestures import perform
    from sim.motion.participants import make_pool
    from sim.world import PersonSpec, World, WorldConfig

    if frames < 2:
        raise CalibrationError(f"frames: need at least 2 per clip (for the AR(1) fit), got {frames}")
    pool = make_pool("lab", participants or (max(p.participant for p in placements) + 1))
    rows: dict[str, list] = {k: [] for k in ("truth", "visible", "in_frame", "estimate", "conf", "found", "distance",
                                             "bearing", "facing", "torso_facing", "light", "clip", "frame",
                                             "participant", "gesture")}
    extra = {} if noise is None else {"noise": noise}
    done = 0
    for light in sorted({p.light for p in placements}):
        world = World(WorldConfig(sensing=sensing, avatar="mesh", robot_dynamics=False, lidar=None, max_people=1,
                                  light_scale=light, **extra), seed=0)
        sensor = world.pose_estimator
        try:
            for clip, pl in enumerate(placements):
                if pl.light != light:
                    continue
                rec = perform(pool[pl.participant], pl.gesture, 0, jitter_lead_in=False)
                world.reset([PersonSpec(rec, distance=pl.distance, bearing=pl.bearing, facing=pl.facing)], seed=pl.seed)
                skip = int(pl.start_s * max(0, len(rec.joints) - frames))
                for _ in range(skip):
                    world.step()
                for k in range(frames):
                    world.step()
                    if sensing == "pixels":
                        sensor.detect(world.camera.read())
                    pose = sensor.pose_of(0)
                    ob = world.observation(0)
                    kp = pose.keypoints
                    for key, v in (("truth", ob.uv), ("visible", ob.visible), ("in_frame", ob.in_frame),
                                   ("estimate", kp[:, :2]), ("conf", kp[:, 2]), ("found", found_parts(kp[:, 2])),
                                   ("distance", ob.distance), ("bearing", pl.bearing), ("facing", pl.facing),
                                   ("torso_facing", ob.facing),
                                   ("light", light), ("clip", clip), ("frame", k), ("participant", pl.participant),
                                   ("gesture", GESTURES.index(pl.gesture) if pl.gesture in GESTURES else -1)):
                        rows[key].append(v)
                done += 1
                if progress is not None:
                    progress(done, len(placements))
        finally:
            world.close()
    dtypes = {"truth": np.float32, "estimate": np.float32, "conf": np.float32, "distance": np.float32,
              "bearing": np.float32, "facing": np.float32, "torso_facing": np.float32, "light": np.float32,
              "clip": np.int32, "frame": np.int32, "participant": np.int32, "gesture": np.int16}
    out = {k: np.asarray(v, dtypes.get(k)) for k, v in rows.items()}
    order = np.lexsort((out["frame"], out["clip"]))   # clips in placement order, whatever the light grouping
    return {k: v[order] for k, v in out.items()}


# --- the fit --------------------------------------------------------------------------------------------------

def _part_rows(pairs: dict, part: str) -> list[tuple[int, slice]]:
    """(row of ``found``, keypoint slice) of a fitted part: one row, or both hands."""
    return [(r, _ROW_SLICES[name]) for r, name in enumerate(FOUND_ROWS) if _ROW_PART[name] == part]


def hand_swaps(pairs: dict) -> np.ndarray:
    """(N, 2) bool: the found left / right hand lies on the other true hand (median error under half its own)."""
    est, truth, inf = pairs["estimate"], pairs["truth"], pairs["in_frame"]
    out = np.zeros((len(est), 2), dtype=bool)
    for k, (own, other) in enumerate(((sk.LEFT_HAND, sk.RIGHT_HAND), (sk.RIGHT_HAND, sk.LEFT_HAND))):
        ok = inf[:, own] & inf[:, other]
        d_own = np.linalg.norm(est[:, own] - truth[:, own], axis=2)
        d_other = np.linalg.norm(est[:, own] - truth[:, other], axis=2)
        with np.errstate(all="ignore"):
            m_own = np.nanmedian(np.where(ok, d_own, np.nan), axis=1)
            m_other = np.nanmedian(np.where(ok, d_other, np.nan), axis=1)
        out[:, k] = pairs["found"][:, 3 + k] & (ok.sum(1) >= 5) & (m_other < 0.5 * m_own)
    return out


def _valid(pairs: dict, row: int, sl: slice, swaps: np.ndarray | None) -> np.ndarray:
    """(N, points) bool: the part was found, the point is visible in truth, and the hand is not swapped."""
    ok = pairs["found"][:, row][:, None] & pairs["visible"][:, sl]
    if swaps is not None and row >= 3:
        ok &= ~swaps[:, row - 3][:, None]
    return ok


def part_errors(pairs: dict, part: str, swaps: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """2-D error magnitudes (px) of a part's found, truly visible points and their distances (swaps left out if given)."""
    mags, dists = [], []
    for row, sl in _part_rows(pairs, part):
        ok = _valid(pairs, row, sl, swaps)
        mag = np.linalg.norm(pairs["estimate"][:, sl] - pairs["truth"][:, sl], axis=2)
        mags.append(mag[ok])
        dists.append(np.broadcast_to(pairs["distance"][:, None], ok.shape)[ok])
    return np.concatenate(mags), np.concatenate(dists)


def fit_binned_rate(d: np.ndarray, y: np.ndarray, edges: Sequence[float] = None) -> tuple[list[float], list[float]]:
    """(bin centres, found rate) over distance bins; each bin gets one pseudo-frame at the overall rate (no empty 0/1)."""
    edges = np.asarray(DIST_BINS if edges is None else edges, np.float64)
    y = np.asarray(y, np.float64)
    overall = float(y.mean()) if len(y) else 0.5
    b = np.digitize(d, edges) - 1
    centres = 0.5 * (edges[:-1] + edges[1:])
    rate = [float((y[b == k].sum() + overall) / (np.sum(b == k) + 1)) for k in range(len(centres))]
    return [round(float(c), 3) for c in centres], rate


def fit_factors(base: np.ndarray, y: np.ndarray, factors: dict[str, tuple[np.ndarray, Sequence[float]]]
                ) -> dict[str, list[float]]:
    """Multiplicative detection factors fitted jointly: found ~ min(1, base * prod_j factor_j[bin of value_j]).

    ``base`` is each frame's rate from distance alone; ``factors`` maps a name to (value per frame, inner bin edges).
    Backfitting: each factor in turn is scaled in each of its bins by the found count over the count the whole model
    predicts there, capped at 1 as the sensor caps it (without the cap this is the maximum-likelihood step of a
    multiplicative rate model), each bin shrunk toward no change by FACTOR_PSEUDO_FRAMES. Fitted one at a time,
    factors of correlated covariates (a hand at the face is high, turned and small) would count the same misses twice.
    """
    y = np.asarray(y, np.float64)
    base = np.asarray(base, np.float64)
    bins = {k: np.searchsorted(np.asarray(e, np.float64), np.asarray(v, np.float64), side="right")
            for k, (v, e) in factors.items()}
    f = {k: np.ones(len(e) + 1) for k, (_, e) in factors.items()}
    for _ in range(FACTOR_ITERATIONS):
        before = {k: v.copy() for k, v in f.items()}
        for k, b in bins.items():
            model = np.minimum(1.0, base * np.prod([f[j][bins[j]] for j in f], axis=0))
            hits = np.bincount(b, y, len(f[k]))
            pred = np.bincount(b, model, len(f[k]))
            seen = np.bincount(b, minlength=len(f[k]))
            prior = FACTOR_PSEUDO_FRAMES * np.where(seen > 0, pred / np.maximum(seen, 1), 1.0)
            f[k] = f[k] * (hits + prior) / (pred + prior)
        if max(float(np.abs(f[k] - before[k]).max()) for k in f) < 1e-6:
            break
    return {k: [round(float(x), 4) for x in v] for k, v in f.items()}


def pair_facing(pairs: dict) -> np.ndarray | None:
    """Per frame, |facing| of the torso from the camera: the sensed one, or the placement's in older pairs files."""
    for key in ("torso_facing", "facing"):
        if key in pairs:
            return np.abs(np.asarray(pairs[key], np.float64))
    return None


def fit_student_t(e: np.ndarray, d: np.ndarray, c1: float | None = None) -> tuple[float, float, float]:
    """(dof, c0, c1) of e ~ Student-t(dof, 0, exp(c0 + c1 log(d / 2.5 m))) by maximum likelihood (c1 held when given)."""
    from scipy.optimize import minimize
    from scipy.special import gammaln

    e = np.asarray(e, np.float64)
    ld = np.log(np.maximum(np.asarray(d, np.float64), 0.1) / REFERENCE_DISTANCE)

    def nll(p):
        nu, c0, slope = math.exp(p[0]), p[1], (p[2] if c1 is None else c1)
        log_s = c0 + slope * ld
        r = e * np.exp(-log_s)
        ll = (gammaln((nu + 1) / 2) - gammaln(nu / 2) - 0.5 * math.log(nu * math.pi) - log_s
              - (nu + 1) / 2 * np.log1p(r * r / nu))
        return -float(np.mean(ll))

    start = np.array([math.log(4.0), math.log(max(np.median(np.abs(e)), 1e-3)), 0.0])
    if c1 is not None:
        start[2] = c1
    res = minimize(nll, start, method="L-BFGS-B", bounds=[(math.log(0.6), math.log(500.0)), (-10, 10), (-6, 6)])
    return float(math.exp(res.x[0])), float(res.x[1]), float(res.x[2] if c1 is None else c1)


def normal_scores(e: np.ndarray, d: np.ndarray, dof: float, c0: float, c1: float) -> np.ndarray:
    """The errors' normal scores under the fitted t: Phi^-1(F_t(e / scale(d)))."""
    from scipy.special import ndtri, stdtr

    s = np.exp(c0 + c1 * np.log(np.maximum(d, 0.1) / REFERENCE_DISTANCE))
    return ndtri(np.clip(stdtr(dof, e / s), 1e-12, 1 - 1e-12))


def shared_fraction(scores: Sequence[tuple[np.ndarray, np.ndarray]], min_points: int = 5) -> float:
    """The share of the normal scores' variance that a part's points have in common within a frame.

    ``scores``: per detection row, (N, points, 2) normal scores and (N, points) validity. With n valid points of
    correlation f, the frame mean m has E[m^2] = f + (1 - f) / n, so f = (E[m^2] - E[1/n]) / (1 - E[1/n]).
    """
    m2, inv = [], []
    for z, ok in scores:
        n = ok.sum(1)
        keep = n >= min_points
        if not np.any(keep):
            continue
        mean = np.where(ok[keep][..., None], z[keep], 0.0).sum(1) / n[keep][:, None]   # (frames, 2)
        m2.append((mean ** 2).ravel())
        inv.append(np.repeat(1.0 / n[keep], 2))
    if not m2:
        return 0.0
    e_m2, e_inv = float(np.mean(np.concatenate(m2))), float(np.mean(np.concatenate(inv)))
    return round(float(np.clip((e_m2 - e_inv) / (1.0 - e_inv), 0.0, 0.95)), 4)


def fit_pairs(pairs: dict, seed: int = 0) -> tuple[dict, dict]:
    """The fit of recorded pairs as the fit file's ``parts`` and ``hands`` sections, plus per-part sample counts."""
    rng = np.random.default_rng(seed)
    swaps = hand_swaps(pairs)
    dist = pairs["distance"].astype(np.float64)
    facing = pair_facing(pairs)
    consecutive = (pairs["clip"][1:] == pairs["clip"][:-1]) & (pairs["frame"][1:] == pairs["frame"][:-1] + 1)
    parts, counts = {}, {}
    for part in FIT_PARTS:
        rows = _part_rows(pairs, part)
        # detection: parts other than the body only on frames whose body was found (Holistic needs the pose first)
        d_in, y_in, y_out, h_in, f_in, s_in, lost, kept, back, missed = [], [], [], [], [], [], 0, 0, 0, 0
        body = pairs["found"][:, 0]
        for row, sl in rows:
            in_view = pairs["in_frame"][:, sl].mean(1) >= 0.5
            cond = np.ones_like(body) if row == 0 else body
            y = pairs["found"][:, row]
            d_in.append(dist[in_view & cond]), y_in.append(y[in_view & cond]), y_out.append(y[~in_view & cond])
            if part == "hands":
                h_in.append(wrist_height(pairs["truth"], ("left", "right")[row - 3])[in_view & cond])
                s_in.append(hand_span(pairs["truth"], ("left", "right")[row - 3])[in_view & cond])
                if facing is not None:
                    f_in.append(facing[in_view & cond])
            prev = consecutive & (in_view & cond)[1:] & (in_view & cond)[:-1] & y[:-1]
            lost += int(np.sum(prev & ~y[1:]))
            kept += int(np.sum(prev))
            gone = consecutive & (in_view & cond)[1:] & (in_view & cond)[:-1] & ~y[:-1]
            back += int(np.sum(gone & y[1:]))
            missed += int(np.sum(gone))
        d_in, y_in, y_out = np.concatenate(d_in), np.concatenate(y_in), np.concatenate(y_out)
        centres, rate = fit_binned_rate(d_in, y_in)
        detection = {"distance_m": centres, "rate": rate,
                     "out_of_frame": float((y_out.sum() + 0.5) / (len(y_out) + 1)),
                     "loss_hazard": float(lost / kept) if kept else 0.0,
                     "recovery": float((back + 0.5) / (missed + 1)),
                     "frames_in_frame": int(len(y_in)), "frames_out_of_frame": int(len(y_out))}
        if part == "hands":
            covariates = {"height": (np.concatenate(h_in), HEIGHT_EDGES), "span": (np.concatenate(s_in), SPAN_EDGES)}
            if f_in:
                covariates["facing"] = (np.concatenate(f_in), FACING_EDGES)
            factors = fit_factors(np.interp(d_in, centres, rate), y_in, covariates)
            for name in ("height", "facing", "span"):
                if name in factors:
                    detection.update({f"{name}_edges": list(covariates[name][1]), f"{name}_factor": factors[name]})
            # how long misses last and how a person's rate varies, by simulation on the rates just fitted
            rates = {}
            for row, sl in rows:
                side = ("left", "right")[row - 3]
                values = {"height": wrist_height(pairs["truth"], side), "span": hand_span(pairs["truth"], side),
                          "facing": facing}
                inside = detection_rate(dist, centres, rate, [(covariates[k][1], factors[k], values[k]) for k in factors])
                rates[row] = np.where(pairs["in_frame"][:, sl].mean(1) >= 0.5, inside, detection["out_of_frame"])
            misses = fit_miss_dynamics(hand_series(pairs, rates), seed)
            detection.update(recovery_measured=detection["recovery"],
                             **{k: misses[k] for k in ("recovery", "flicker_share", "person_sigma", "person_shared")},
                             miss_fit={k: misses[k] for k in ("objective", "observed", "fitted")})
        # error: both axes of every valid point, a seeded subsample for the t fit
        comps, cd, mags, confs = [], [], [], []
        z_all = []
        for row, sl in rows:
            ok = _valid(pairs, row, sl, swaps)
            e = (pairs["estimate"][:, sl] - pairs["truth"][:, sl]).astype(np.float64)
            comps.append(e[ok].ravel())
            cd.append(np.repeat(np.broadcast_to(dist[:, None], ok.shape)[ok], 2))
            mags.append(np.linalg.norm(e[ok], axis=1))
            confs.append(pairs["conf"][:, sl][ok])
            z_all.append((e, ok))
        comps, cd, mags, confs = map(np.concatenate, (comps, cd, mags, confs))
        counts[part] = {"points": int(len(mags)), "frames": int(sum(pairs["found"][:, r].sum() for r, _ in rows))}
        if len(comps) < 200:
            parts[part] = {"detection": detection, "error": None, "confidence": None}
            continue
        # Seen over less than a metre of distance (the feet, only far away), a part takes the body's distance exponent.
        narrow = part != "body" and np.percentile(cd, 95) - np.percentile(cd, 5) < 1.0
        hold = parts["body"]["error"]["scale_log"][1] if narrow and parts.get("body", {}).get("error") else None
        pick = rng.choice(len(comps), MAX_FIT_SAMPLES, replace=False) if len(comps) > MAX_FIT_SAMPLES else slice(None)
        dof, c0, c1 = fit_student_t(comps[pick], cd[pick], hold)
        # Each point has a systematic offset (MediaPipe's joints are not COCO's): its median error in units of the scale,
        # removed before the t is refitted (the distance exponent held) on what is left.
        size = rows[0][1].stop - rows[0][1].start
        s1 = np.exp(c0 + c1 * np.log(np.maximum(dist, 0.1) / REFERENCE_DISTANCE))[:, None, None]
        acc = [[] for _ in range(size)]
        for e, ok in z_all:
            u = e / s1
            for k in range(size):
                acc[k].append(u[ok[:, k], k])
        bias = np.zeros((size, 2))
        for k in range(size):
            a = np.concatenate(acc[k])
            if len(a) >= 20:
                bias[k] = np.median(a, axis=0)
        comps = np.concatenate([(e - s1 * bias[None])[ok].ravel() for e, ok in z_all])
        pick = rng.choice(len(comps), MAX_FIT_SAMPLES, replace=False) if len(comps) > MAX_FIT_SAMPLES else slice(None)
        dof, c0_res, _ = fit_student_t(comps[pick], cd[pick], c1)
        bias *= math.exp(c0 - c0_res)   # in units of the residual's scale, the one the file stores
        c0 = c0_res
        s2 = np.exp(c0 + c1 * np.log(np.maximum(dist, 0.1) / REFERENCE_DISTANCE))[:, None, None]
        # AR(1) of the residual's normal scores over consecutive frames, point by point
        scores = [(normal_scores(e - s2 * bias[None], np.broadcast_to(dist[:, None, None], e.shape), dof, c0, c1), ok)
                  for e, ok in z_all]
        z0, z1 = [], []
        for z, ok in scores:
            both = consecutive[:, None] & ok[1:] & ok[:-1]
            z0.append(z[:-1][both].ravel()), z1.append(z[1:][both].ravel())
        z0, z1 = np.concatenate(z0), np.concatenate(z1)
        ar1 = float(np.clip(np.corrcoef(z0, z1)[0, 1], -0.99, 0.99)) if len(z0) > 10 else 0.0
        shared = shared_fraction(scores)
        # confidence per error bin (quantile edges)
        edges = np.unique(np.round(np.quantile(mags, np.arange(1, CONF_BINS) / CONF_BINS), 3))
        edges = edges[edges > 0]
        b = np.searchsorted(edges, mags)
        mean = [float(confs[b == k].mean()) if np.any(b == k) else float(confs.mean()) for k in range(len(edges) + 1)]
        std = [float(confs[b == k].std()) if np.any(b == k) else 0.0 for k in range(len(edges) + 1)]
        parts[part] = {"detection": detection,
                       "error": {"dof": dof, "scale_log": [c0, c1], "ar1": ar1, "shared": shared,
                                 "point_bias": [[round(float(x), 4) for x in b] for b in bias],
                                 "distance_exponent_from": "body" if hold is not None else part,
                                 "median_px": float(np.median(mags))},
                       "confidence": {"edges_px": edges.tolist(), "mean": mean, "std": std}}
    for part in FIT_PARTS:   # too few visible points (feet seldom show at 1.5-4 m): borrow the body's error model
        if parts[part]["error"] is None:
            size = _part_rows(pairs, part)[0][1].stop - _part_rows(pairs, part)[0][1].start
            parts[part]["error"] = dict(parts["body"]["error"], borrowed_from="body", point_bias=[[0.0, 0.0]] * size)
            parts[part]["confidence"] = parts["body"]["confidence"]
    found_hands = pairs["found"][:, 3:5]
    hands = {"swap_rate": float(swaps.sum() / max(found_hands.sum(), 1)), "swapped_frames": int(swaps.sum()),
             "lost_rate": parts["hands"]["detection"]["loss_hazard"]}
    return {"parts": parts, "hands": hands}, counts


def fit_document(pairs: dict, command: str, seed: int = 0) -> dict:
    """The whole fit file: format, provenance (command, date, machine, pairs, source avatar), parts and hands."""
    from sg.core.machine import describe_machine

    sections, counts = fit_pairs(pairs, seed)
    doc = {"format": FIT_FORMAT,
           "source": {"estimator": "MediaPipe Holistic model_complexity=1 (sim.pixel_sensor.PixelSensor)",
                      "avatar": "mesh", "participants": "lab pool", "gestures": list(GESTURES),
                      "command": command, "date": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
                      "machine": describe_machine(), "frames": int(len(pairs["distance"])),
                      "clips": int(len(np.unique(pairs["clip"]))), "pairs": counts,
                      "distance_m": [round(float(pairs["distance"].min()), 3), round(float(pairs["distance"].max()), 3)]},
           "reference_distance_m": REFERENCE_DISTANCE, "fps": 30.0,
           "model": ("detection: P(found | >= half the part in frame, and the body found) = rate interpolated over "
                     "distance_m (hands: times the height, facing and span factors), else out_of_frame; a chain per 30-fps "
                     "frame (sim.sensors.detection_step): a miss lasts one frame with probability flicker_share, else "
                     "it is a loss that ends with probability recovery per frame, the stationary rate being the rate "
                     "moved by the person's trial-long probit offset of spread person_sigma (person_rate; the hands "
                     "share person_shared of it). recovery_measured: P(found | missed before), as counted. error px: exp(c0 + c1 log(d / 2.5)) * (point_bias "
                     "+ Student-t(dof) per axis), the t drawn from AR(1) ar1 normal scores (a Gaussian copula) whose "
                     "innovations the part's points share by the fraction shared; "
                     "occluded points x occluded_sigma_mult. confidence: mean + std * N(0,1) of the bin of |error| "
                     "(edges_px). hands.swap_rate: a found hand is reported on the other hand. d: head camera to "
                     "mid-hip, m."),
           **sections}
    validate_fit(doc, "<new fit>")   # what we write must load
    return doc


# --- validation and report ---------------------------------------------------------------------------------------

def detection_by_distance(pairs: dict) -> dict[str, list[float | None]]:
    """Per part, the fraction of frames it was found in each ``DIST_BINS`` interval (all frames, as ``measure`` counts)."""
    b = np.digitize(pairs["distance"], DIST_BINS) - 1
    out = {}
    for part in FIT_PARTS:
        ys = np.stack([pairs["found"][:, r] for r, _ in _part_rows(pairs, part)], 1)
        out[part] = [float(ys[b == k].mean()) if np.any(b == k) else None for k in range(len(DIST_BINS) - 1)]
    return out


def _hands_in_view(pairs: dict):
    """(row of ``found``, side, frames on which that hand is at least half in frame and the body was found)."""
    for row, side in ((3, "left"), (4, "right")):
        yield row, side, (pairs["in_frame"][:, _ROW_SLICES[FOUND_ROWS[row]]].mean(1) >= 0.5) & pairs["found"][:, 0]


def hand_detection_by(pairs: dict, by: str) -> list[float | None]:
    """Fraction of in-frame hands found (on frames whose body was found) per bin of ``by``: the wrist's height on
    the torso (``HEIGHT_EDGES``), the torso's |facing| (``FACING_EDGES``) or the hand's span (``SPAN_EDGES``)."""
    edges = {"height": HEIGHT_EDGES, "facing": FACING_EDGES, "span": SPAN_EDGES}[by]
    facing = pair_facing(pairs) if by == "facing" else None
    if by == "facing" and facing is None:
        return [None] * (len(edges) + 1)
    hits = np.zeros(len(edges) + 1)
    seen = np.zeros(len(edges) + 1)
    for row, side, ok in _hands_in_view(pairs):
        value = facing if by == "facing" else {"height": wrist_height, "span": hand_span}[by](pairs["truth"], side)
        b = np.searchsorted(np.asarray(edges), value[ok], side="right")
        np.add.at(hits, b, pairs["found"][ok, row])
        np.add.at(seen, b, 1)
    return [float(h / n) if n else None for h, n in zip(hits, seen)]


def hand_series(pairs: dict, rates: dict[int, np.ndarray] | None = None):
    """The pairs' per-(clip, hand) series for ``sim.miss_dynamics`` (rates per hand row, or none)."""
    return series_from_pairs(pairs, {row: ok for row, _, ok in _hands_in_view(pairs)}, rates)


def hand_misses(pairs: dict) -> dict:
    """``sim.miss_dynamics.miss_statistics`` of the pairs' hands: clip histogram, miss runs, left-right correlation."""
    s = hand_series(pairs)
    out = miss_statistics(s.found, s.mask, s.clip)
    return {k: (np.round(v, 4).tolist() if isinstance(v, np.ndarray) else v) for k, v in out.items()}


def clip_detection_histogram(pairs: dict) -> list[float]:
    """Share of (clip, hand) pairs by the fraction of the clip's frames in which the in-frame hand was found, in the
    bins of ``sim.miss_dynamics.CLIP_RATE_EDGES`` (the last: every frame). Holistic mostly finds a hand throughout or loses it for long;
    a sensor with the right per-frame rate but independent misses fills the middle bins instead."""
    return hand_misses(pairs)["clip_histogram"]


def compare(pixels: dict, fitted: dict) -> dict:
    """KS of the per-part 2-D error magnitudes, medians, detection rates by distance and confidence by error, both sources."""
    from scipy.stats import ks_2samp

    out = {"ks": {}, "median_error_px": {}, "p90_error_px": {}, "points": {},
           "detection_by_distance": {"bins_m": list(DIST_BINS), "pixels": detection_by_distance(pixels),
                                     "fitted": detection_by_distance(fitted)},
           "hand_detection_by_height": {"edges": list(HEIGHT_EDGES), "pixels": hand_detection_by(pixels, "height"),
                                        "fitted": hand_detection_by(fitted, "height")},
           "hand_detection_by_facing": {"edges": list(FACING_EDGES), "pixels": hand_detection_by(pixels, "facing"),
                                        "fitted": hand_detection_by(fitted, "facing")},
           "hand_detection_by_span": {"edges": list(SPAN_EDGES), "pixels": hand_detection_by(pixels, "span"),
                                      "fitted": hand_detection_by(fitted, "span")},
           "hand_misses": {"pixels": hand_misses(pixels), "fitted": hand_misses(fitted)}}
    for part in FIT_PARTS:
        a, _ = part_errors(pixels, part)
        b, _ = part_errors(fitted, part)
        out["points"][part] = [int(len(a)), int(len(b))]
        if len(a) < 20 or len(b) < 20:
            out["ks"][part] = None
            continue
        out["ks"][part] = round(float(ks_2samp(a, b).statistic), 4)
        out["median_error_px"][part] = [round(float(np.median(a)), 2), round(float(np.median(b)), 2)]
        out["p90_error_px"][part] = [round(float(np.percentile(a, 90)), 2), round(float(np.percentile(b, 90)), 2)]
    return out


def _plots(folder: Path, pixels: dict, fitted: dict, cmp: dict) -> list[str]:
    from sg.recognition.plots import new_figure, save_png

    def panels():
        fig = new_figure(16, 3.6, dpi=90)
        return fig, fig.subplots(1, 4)

    names = []
    fig, axes = panels()
    for ax, part in zip(axes, FIT_PARTS):
        a, _ = part_errors(pixels, part)
        b, _ = part_errors(fitted, part)
        if len(a) and len(b):
            top = float(np.percentile(np.concatenate([a, b]), 99))
            bins = np.linspace(0, max(top, 1.0), 50)
            ax.hist(a, bins, density=True, alpha=0.5, label="pixels (MediaPipe)")
            ax.hist(b, bins, density=True, alpha=0.5, label="rendered, fitted")
        ax.set_title(f"{part}: KS {cmp['ks'][part]}")
        ax.set_xlabel("2-D error, px")
    axes[0].legend()
    names.append(save_png(fig, folder / "error_histograms.png").name)

    fig, axes = panels()
    for ax, part in zip(axes, FIT_PARTS):
        for src, pairs in (("pixels", pixels), ("fitted", fitted)):
            mags, confs = [], []
            for row, sl in _part_rows(pairs, part):
                ok = _valid(pairs, row, sl, None)
                mags.append(np.linalg.norm(pairs["estimate"][:, sl] - pairs["truth"][:, sl], axis=2)[ok])
                confs.append(pairs["conf"][:, sl][ok])
            mags, confs = np.concatenate(mags), np.concatenate(confs)
            if len(mags) < 20:
                continue
            confs = np.round(confs, 3)   # float32 noise would split a fixed confidence into bins
            inner = np.unique(np.quantile(confs, np.linspace(0, 1, 9))[1:-1])   # one bin when the confidence is fixed
            b = np.searchsorted(inner, confs, side="right")
            xs = [confs[b == k].mean() for k in range(len(inner) + 1) if np.any(b == k)]
            ys = [np.mean(mags[b == k] <= 5.0) for k in range(len(inner) + 1) if np.any(b == k)]
            ax.plot(xs, ys, "o-", label=src)
        ax.plot([0, 1], [0, 1], ":", color="grey")
        ax.set_xlim(0, 1.02), ax.set_ylim(0, 1.02)
        ax.set_title(part), ax.set_xlabel("confidence (bin mean)")
    axes[0].set_ylabel("fraction with error <= 5 px")
    axes[0].legend()
    names.append(save_png(fig, folder / "confidence_reliability.png").name)

    fig, axes = panels()
    det = cmp["detection_by_distance"]
    mids = 0.5 * (np.array(DIST_BINS[:-1]) + np.array(DIST_BINS[1:]))
    for ax, part in zip(axes, FIT_PARTS):
        for src in ("pixels", "fitted"):
            ys = [np.nan if v is None else v for v in det[src][part]]
            ax.plot(mids, ys, "o-", label=src)
        ax.set_ylim(0, 1.05), ax.set_title(part), ax.set_xlabel("distance, m")
    axes[0].set_ylabel("fraction of frames found")
    axes[0].legend()
    names.append(save_png(fig, folder / "detection_vs_distance.png").name)
    return names


def _report_md(report: dict) -> str:
    c, fit = report["comparison"], report["fit"]
    title = "Fitting the rendered sensor to the pixel sensor" if report["refit"] else "Validating a fitted rendered sensor"
    lines = [f"# {title}", "", f"Command: `{report['command']}`  ",
             *([] if report["refit"] else [f"Fit: {report['fit_file']}, made by `{report['fit_command']}`  "]),
             f"Date: {report['date']}  ", f"Machine: {report['machine']}  ",
             f"Frames: {report['frames']} in {report['clips']} clips (mesh avatars, lab pool); "
             f"pixels {report['seconds']['pixels']:.0f} s, fitted {report['seconds']['fitted']:.0f} s", "",
             "## Two-sample KS of the 2-D error (goal <= 0.1)", "",
             ("On the placements the fit was made from; `--validate FIT --seed <other>` checks held-out ones." if report["refit"]
              else "On these placements, which the fit did not see unless its seed and sizes were these."), "",
             "| part | KS | median px pixels / fitted | p90 px pixels / fitted | points pixels / fitted |",
             "|---|---|---|---|---|"]
    for part in FIT_PARTS:
        ks = c["ks"][part]
        med, p90 = c["median_error_px"].get(part, ["-", "-"]), c["p90_error_px"].get(part, ["-", "-"])
        lines.append(f"| {part} | {'-' if ks is None else f'{ks:.3f}'} | {med[0]} / {med[1]} | {p90[0]} / {p90[1]} | "
                     f"{c['points'][part][0]} / {c['points'][part][1]} |")
    det = c["detection_by_distance"]
    bins = det["bins_m"]
    lines += ["", "## Detection rate by distance (pixels / fitted)", "",
              "| part | " + " | ".join(f"{a:g}-{min(b, 4.0):g} m" for a, b in zip(bins, bins[1:])) + " |",
              "|---|" + "---|" * (len(bins) - 1)]
    fmt = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
    for part in FIT_PARTS:
        cells = [f"{fmt(a)} / {fmt(b)}" for a, b in zip(det["pixels"][part], det["fitted"][part])]
        lines.append(f"| {part} | " + " | ".join(cells) + " |")
    for key, title in (("hand_detection_by_height", "wrist height on the torso (0 shoulder, 1 hip"),
                       ("hand_detection_by_facing", "how far the torso is turned from the camera (|facing|, rad"),
                       ("hand_detection_by_span", "how large the hand looks (its box over the torso's length")):
        hd = c.get(key)
        if not hd:
            continue
        e = hd["edges"]
        names = [f"< {e[0]:g}"] + [f"{a:g}-{b:g}" for a, b in zip(e, e[1:])] + [f">= {e[-1]:g}"]
        lines += ["", f"## Hand detection by {title}; pixels / fitted)", "",
                  "| " + " | ".join(names) + " |", "|" + "---|" * len(names),
                  "| " + " | ".join(f"{fmt(a)} / {fmt(b)}" for a, b in zip(hd["pixels"], hd["fitted"])) + " |"]
    hm = c.get("hand_misses")
    if hm:
        px, ft = hm["pixels"], hm["fitted"]
        lines += ["", "## Clips by the share of their frames in which a hand was found (pixels / fitted)", "",
                  "| < 0.1 | 0.1-0.5 | 0.5-0.9 | 0.9-1 | every frame |", "|---|---|---|---|---|",
                  "| " + " | ".join(f"{fmt(a)} / {fmt(b)}" for a, b in zip(px["clip_histogram"], ft["clip_histogram"]))
                  + " |", "", "## Runs of hand misses per (clip, hand), by length in frames (pixels / fitted)", "",
                  "| 1 | 2 | 3 | 4-7 | 8-15 | 16+ | still missed at the clip's end | left-right correlation of clip rates |",
                  "|---|---|---|---|---|---|---|---|",
                  "| " + " | ".join(f"{fmt(a)} / {fmt(b)}" for a, b in zip(px["runs"], ft["runs"]))
                  + f" | {fmt(px['left_right'])} / {fmt(ft['left_right'])} |"]
    lines += ["", "## Fitted parameters", "", "| part | found rate per bin | out of frame | loss hazard | recovery "
              "| flickers | person spread (hands shared) | dof | "
              "scale at 2.5 m px | scale exponent | AR(1) | shared |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for part in FIT_PARTS:
        p = fit["parts"][part]
        dd, e = p["detection"], p["error"]
        rates = " ".join(f"{r:.2f}" for r in dd["rate"])
        lines.append(f"| {part} | {rates} | {dd['out_of_frame']:.2f} | {dd['loss_hazard']:.3f} | "
                     f"{dd['recovery']:.3f} | {dd.get('flicker_share', 0.0):.2f} | {dd.get('person_sigma', 0.0):.2f} "
                     f"({dd.get('person_shared', 0.0):.1f}) | "
                     f"{e['dof']:.1f} | {math.exp(e['scale_log'][0]):.2f} | {e['scale_log'][1]:.2f} | {e['ar1']:.2f} | "
                     f"{e.get('shared', 0.0):.2f} |"
                     + (" (body's)" if "borrowed_from" in e else ""))
    lines += ["", f"Hands: swap rate {fit['hands']['swap_rate']:.4f} per found hand-frame, lost rate (loss hazard) "
              f"{fit['hands']['lost_rate']:.4f}.", "",
              "![errors](error_histograms.png)", "", "![confidence](confidence_reliability.png)", "",
              "![detection](detection_vs_distance.png)", ""]
    return "\n".join(lines)


def build_parser():
    """The sg-calibrate-sensor command line."""
    from sg.core.cli import make_parser

    p = make_parser("sg-calibrate-sensor", "Fit the rendered sensor's noise (detection, 2-D error, AR(1), confidence, "
                    "hand swaps) to MediaPipe Holistic on mesh avatars, validate it by KS, write the fit file and a "
                    "report. See docs/sensing.md, 'Fitting the rendered sensor'.")
    p.add_argument("--out", default=None, help="run folder; unset: runs/calibrate-<UTC time>")
    p.add_argument("--fit", default=str(DEFAULT_FIT_PATH), help="where the fitted JSON is written")
    p.add_argument("--participants", type=int, default=4, help="lab-pool participants")
    p.add_argument("--clips", type=int, default=3, help="clips per participant and gesture (random placement and light)")
    p.add_argument("--frames", type=int, default=32, help="consecutive 30-fps frames sensed per clip")
    p.add_argument("--seed", type=int, default=0, help="seed of the placements and of the fit's subsample")
    p.add_argument("--validate", default=None, metavar="FIT",
                   help="only validate this fit file on the placements (e.g. held-out ones with another --seed), "
                   "writing no fit; unset: fit, write --fit, then validate")
    p.add_argument("--pairs", default=None, help="refit from the pairs-pixels.npz of an earlier run with the same "
                   "placement flags; unset: run MediaPipe")
    return p


def _load_pairs(path: str) -> dict:
    try:
        with np.load(path) as z:
            pairs = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise CalibrationError(f"{path}: cannot read pairs ({exc})") from exc
    missing = [k for k in ("truth", "visible", "in_frame", "estimate", "conf", "found", "distance", "clip", "frame")
               if k not in pairs]
    if missing:
        raise CalibrationError(f"{path}: missing field(s) {', '.join(missing)}")
    return pairs


def run(args, command: str) -> Path:
    """Record (or load) pixel pairs, fit, write the fit file, regenerate with the fitted rendered sensor, report."""
    from sg.core.io import atomic_output, atomic_write_json, atomic_write_text, new_run_folder
    from sg.core.machine import describe_machine
    from sim.sensors import PoseNoiseConfig

    for name in ("participants", "clips", "frames"):
        if getattr(args, name) < (2 if name == "frames" else 1):
            raise CalibrationError(f"--{name}: must be at least {2 if name == 'frames' else 1}, got {getattr(args, name)}")
    folder = Path(args.out) if args.out else new_run_folder("runs", "calibrate")
    folder.mkdir(parents=True, exist_ok=True)
    placements = make_placements(args.participants, args.clips, args.seed)
    t0 = time.perf_counter()
    if args.pairs:
        pixels = _load_pairs(args.pairs)
    else:
        pixels = record(placements, args.frames, "pixels", participants=args.participants,
                        progress=lambda k, n: print(f"pixels: clip {k}/{n}", file=sys.stderr, flush=True))
        with atomic_output(folder / "pairs-pixels.npz", suffix=".npz") as tmp:
            np.savez_compressed(tmp, **pixels)
    t_pixels = time.perf_counter() - t0
    if args.validate:   # an existing fit on these placements (held-out ones when its --seed differs), no refit
        noise = PoseNoiseConfig.from_fit(args.validate)
        doc = json.loads(Path(args.validate).read_text(encoding="utf-8"))
        fit_file = str(args.validate)
    else:
        doc = fit_document(pixels, command, args.seed)
        atomic_write_json(args.fit, doc)
        atomic_write_json(folder / "fitted_mediapipe.json", doc)
        noise = PoseNoiseConfig.from_fit(args.fit)
        fit_file = str(args.fit)
    t0 = time.perf_counter()
    frames = int(np.max(pixels["frame"]) + 1)
    fitted = record(placements, frames, "rendered", noise=noise, participants=args.participants)
    t_fitted = time.perf_counter() - t0
    if fitted["truth"].shape != pixels["truth"].shape or not np.allclose(fitted["truth"], pixels["truth"], atol=1e-3):
        raise CalibrationError("the fitted run's truth differs from the pixel run's (different placements or --pairs "
                               "from another setting): rerun with the same --participants, --clips, --frames and --seed")
    with atomic_output(folder / "pairs-fitted.npz", suffix=".npz") as tmp:
        np.savez_compressed(tmp, **fitted)
    cmp = compare(pixels, fitted)
    report = {"command": command, "date": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
              "machine": describe_machine(), "refit": not args.validate, "fit_command": doc["source"]["command"],
              "frames": int(len(pixels["distance"])), "clips": int(len(np.unique(pixels["clip"]))),
              "seconds": {"pixels": round(t_pixels, 1), "fitted": round(t_fitted, 1)},
              "fit_file": fit_file, "comparison": cmp, "fit": doc}
    report["pictures"] = _plots(folder, pixels, fitted, cmp)
    atomic_write_json(folder / "report.json", report)
    atomic_write_text(folder / "report.md", _report_md(report))
    return folder


def main(argv: Sequence[str] | None = None) -> int:
    """sg-calibrate-sensor entry point (exit 2 with one line on a bad setting or file)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    command = "python -m sim.calibrate " + " ".join(argv)
    try:
        folder = run(args, command.strip())
    except (CalibrationError, SensorError) as exc:
        print(f"sg-calibrate-sensor: {exc}", file=sys.stderr)
        return 2
    report = (folder / "report.md").read_text(encoding="utf-8")
    print(report.split("## Fitted parameters")[0].rstrip())
    print(f"\nwrote {'' if args.validate else f'{args.fit} and '}{folder}/report.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
