"""Which faults a trial of the campaign suffers, drawn from its seed alone.

A ``FaultPlan`` is a pure function of (campaign seed, trial index, stratum): the same command gives
the same faults whatever machine, worker count or Ray cluster runs it. Every trial combines one to
four faults of ``FAULTS`` (each with its drawn parameters); a stratum can force one fault in
(the moving-person stratum always has ``person_approaches``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

# name -> modes it exists in ("fast": trace replay, "full": the MuJoCo world)
FAULTS: dict[str, tuple[str, ...]] = {
    "dropped_frames": ("fast", "full"),      # camera reads time out at random
    "late_frames": ("fast", "full"),         # a frame arrives one period late (the one after it is lost)
    "frozen_camera": ("fast", "full"),       # the same image for a span, with advancing timestamps
    "detector_misses": ("fast", "full"),     # nobody detected for a span, and at random
    "ghost_detections": ("fast", "full"),    # a confident person box where nobody stands
    "track_switch": ("fast", "full"),        # every track id jumps mid-trial
    "zero_confidence": ("fast", "full"),     # all keypoints at confidence 0 for a span
    "depth_dropout": ("fast", "full"),       # no depth reading for a span (distance unknown)
    "depth_spike": ("fast", "full"),         # single-frame depth readings off by metres
    "odometry_drift": ("fast", "full"),      # the robot's odometry drifts in position and heading
    "perception_stall": ("fast", "full"),    # no frame reaches perception for 0.2-2 s
    "person_leaves": ("full",),              # the participant walks off mid-gesture
    "crossing_person": ("full",),            # a second person walks between robot and participant
    "person_approaches": ("fast", "full"),   # the participant walks toward the robot while it approaches
}

STRATA = ("random", "moving_person")


@dataclass(frozen=True)
class FaultPlan:
    """The faults of one trial and their parameters (seconds on the trial clock, metres, rad)."""

    seed: int
    faults: tuple[str, ...]
    params: dict = field(default_factory=dict)

    def has(self, name: str) -> bool:
        """Whether the trial suffers fault ``name``."""
        return name in self.faults

    def describe(self) -> str:
        """The faults as one CSV-safe word list."""
        return "+".join(self.faults) if self.faults else "none"

    def params_json(self) -> str:
        """The parameters as compact JSON."""
        return json.dumps(self.params, sort_keys=True, separators=(",", ":"))


def _span(rng: np.random.Generator, t_max: float, length: tuple[float, float]) -> list[float]:
    start = float(rng.uniform(0.3, max(t_max, 0.6)))
    return [round(start, 3), round(start + float(rng.uniform(*length)), 3)]


def draw_plan(campaign_seed: int, index: int, mode: str, stratum: str = "random", horizon_s: float = 8.0) -> FaultPlan:
    """The faults of trial ``index`` of a campaign: 1 to 4 of those ``mode`` has, with their parameters."""
    if mode not in ("fast", "full"):
        raise ValueError(f"mode: expected 'fast' or 'full', got {mode!r}")
    if stratum not in STRATA:
        raise ValueError(f"stratum: expected one of {STRATA}, got {stratum!r}")
    seed = int(np.random.SeedSequence([campaign_seed, index, 0xFA17]).generate_state(1)[0])
    rng = np.random.default_rng(seed)
    names = [n for n, modes in FAULTS.items() if mode in modes]
    k = int(rng.integers(1, 5))
    chosen = set(rng.choice(names, size=k, replace=False).tolist())
    if stratum == "moving_person":
        chosen.add("person_approaches")
    p: dict = {}
    for name in sorted(chosen):
        if name == "dropped_frames":
            p[name] = {"p": round(float(rng.uniform(0.05, 0.4)), 3)}
        elif name == "late_frames":
            p[name] = {"p": round(float(rng.uniform(0.05, 0.3)), 3)}
        elif name == "frozen_camera":
            p[name] = {"span": _span(rng, horizon_s, (0.3, 2.0))}
        elif name == "detector_misses":
            p[name] = {"span": _span(rng, horizon_s, (0.2, 1.5)), "p": round(float(rng.uniform(0.0, 0.3)), 3)}
        elif name == "ghost_detections":
            p[name] = {"p": round(float(rng.uniform(0.1, 1.0)), 3), "x": round(float(rng.uniform(0.02, 0.7)), 3),
                       "distance_m": round(float(rng.uniform(0.8, 4.0)), 3)}
        elif name == "track_switch":
            p[name] = {"at_s": round(float(rng.uniform(0.5, horizon_s)), 3)}
        elif name == "zero_confidence":
            p[name] = {"span": _span(rng, horizon_s, (0.3, 3.0))}
        elif name == "depth_dropout":
            p[name] = {"span": _span(rng, horizon_s, (0.2, 2.0))}
        elif name == "depth_spike":
            p[name] = {"p": round(float(rng.uniform(0.02, 0.2)), 3), "offset_m": round(float(rng.uniform(-1.5, 3.0)), 3)}
        elif name == "odometry_drift":
            p[name] = {"xy_m_per_s": round(float(rng.uniform(0.0, 0.08)), 4),
                       "yaw_rad_per_s": round(float(rng.uniform(-0.05, 0.05)), 4)}
        elif name == "perception_stall":
            p[name] = {"span": _span(rng, horizon_s, (0.2, 2.0))}
        elif name == "person_leaves":
            p[name] = {"speed_m_s": round(float(rng.uniform(0.5, 1.5)), 3), "side": int(rng.choice([-1, 1]))}
        elif name == "crossing_person":
            p[name] = {"distance_m": round(float(rng.uniform(1.2, 2.0)), 3), "speed_m_s": round(float(rng.uniform(0.5, 1.4)), 3),
                       "start_s": round(float(rng.uniform(0.0, horizon_s - 2.0)), 3)}
        elif name == "person_approaches":
            p[name] = {"speed_m_s": round(float(rng.uniform(0.3, 1.2)), 3), "after_stroke_s": round(float(rng.uniform(-1.0, 2.0)), 3),
                       "walk_s": round(float(rng.uniform(1.0, 3.0)), 3)}
    return FaultPlan(seed, tuple(sorted(chosen)), p)


def active(span: list[float] | tuple[float, float], t: float) -> bool:
    """Whether trial time ``t`` lies in ``[start, end)``."""
    return span[0] <= t < span[1]
