"""Participants: anthropometry, handedness, tempo, posture habits, gesture style, clothing colours.

A participant is drawn entirely from its own seed (``Participant.sample``), so the same seed
always gives the same person. The pools of docs/protocols.md (lab 10, adapt 5, live 5, and heldout 5:
P4's test subjects, who never deploy) use disjoint seed ranges, so no two participants of different
pools share a seed or any draw.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim.motion.human import Body

POOL_SIZES = {"lab": 10, "adapt": 5, "live": 5, "heldout": 5}
_POOL_SEED_BASE = {"lab": 100_000, "adapt": 200_000, "live": 300_000, "heldout": 400_000}
_POOL_CAPACITY = 100_000
# Each pool includes left-handed people (about 10-20% of adults): these pool positions are.
_LEFT_HANDED = {"lab": (3, 8), "adapt": (2,), "live": (4,), "heldout": (1,)}

_SKIN = np.array([
    [0.96, 0.80, 0.69], [0.92, 0.73, 0.60], [0.85, 0.65, 0.52], [0.76, 0.57, 0.44],
    [0.63, 0.45, 0.33], [0.49, 0.33, 0.24], [0.36, 0.24, 0.17], [0.88, 0.70, 0.58],
])
_HAIR = np.array([
    [0.07, 0.06, 0.05], [0.20, 0.13, 0.08], [0.38, 0.25, 0.14], [0.62, 0.47, 0.28],
    [0.55, 0.25, 0.12], [0.55, 0.55, 0.55], [0.12, 0.09, 0.08],
])
_TROUSERS = np.array([
    [0.12, 0.13, 0.16], [0.16, 0.22, 0.38], [0.45, 0.40, 0.30], [0.25, 0.25, 0.25], [0.30, 0.32, 0.26],
])


@dataclass(frozen=True)
class Participant:
    """One simulated person. Angles in radians, lengths in metres, tempo/amplitude as factors (1 = average)."""

    participant_id: str
    pool: str
    seed: int
    stature_m: float
    handedness: str                 # "right" | "left"
    tempo: float                    # >1 moves faster
    amplitude: float                # >1 bigger gesture excursions
    proportions: dict = field(default_factory=dict)   # Body.from_stature factors
    posture: dict = field(default_factory=dict)       # standing habits
    micro: dict = field(default_factory=dict)         # breathing, sway, head motion
    style: dict = field(default_factory=dict)         # how this person performs each gesture
    appearance: dict = field(default_factory=dict)    # skin, shirt, trousers, hair: RGB in [0, 1]

    @property
    def dominant(self) -> int:
        """Index of the dominant side: 0 left, 1 right (sim.motion.human.LEFT / RIGHT)."""
        return 0 if self.handedness == "left" else 1

    def body(self) -> Body:
        """The participant's segment dimensions."""
        return Body.from_stature(self.stature_m, **self.proportions)

    def as_meta(self) -> dict:
        """JSON-ready description stored in each recording's meta."""
        return {
            "pool": self.pool, "seed": self.seed, "stature_m": round(self.stature_m, 4),
            "handedness": self.handedness, "tempo": round(self.tempo, 4), "amplitude": round(self.amplitude, 4),
            "style": self.style, "appearance": self.appearance,
        }

    @classmethod
    def sample(cls, participant_id: str, pool: str, seed: int, handedness: str | None = None) -> "Participant":
        """Draw every trait of a participant from ``seed`` (``handedness`` may be fixed by the pool)."""
        rng = np.random.default_rng(seed)
        female = rng.random() < 0.5
        stature = float(np.clip(rng.normal(1.63, 0.065) if female else rng.normal(1.77, 0.07), 1.50, 1.95))
        drawn_hand = "left" if rng.random() < 0.12 else "right"
        proportions = {
            "arm": float(rng.normal(1.0, 0.025)), "leg": float(rng.normal(1.0, 0.025)),
            "shoulders": float(rng.normal(0.95 if female else 1.03, 0.03)), "hips": float(rng.normal(1.05 if female else 0.97, 0.03)),
            "head": float(rng.normal(1.0, 0.025)), "hand": float(rng.normal(0.96 if female else 1.02, 0.03)),
            "trunk": float(rng.normal(1.0, 0.03)),
        }
        posture = {
            "slouch": float(rng.uniform(-0.03, 0.12)),          # forward trunk flexion
            "head_pitch": float(rng.normal(0.0, 0.06)),
            "head_roll": float(rng.normal(0.0, 0.04)),
            "head_yaw": float(rng.normal(0.0, 0.04)),
            "stance_extra": float(rng.uniform(-0.01, 0.07)),    # feet wider than the hips
            "toe_out": float(rng.uniform(0.05, 0.3)),
            "shoulder_elev": float(rng.normal(0.0, 0.04)),
            "rest_arms": str(rng.choice(["hang", "hang", "clasp_front", "clasp_back"])),
            "weight_shift": float(rng.uniform(0.0, 1.0)),
            "elbow_out": float(rng.uniform(0.1, 0.45)),
        }
        micro = {
            "breath_hz": float(rng.uniform(0.2, 0.33)), "breath_depth": float(rng.uniform(0.006, 0.018)),
            "sway_m": float(rng.uniform(0.004, 0.014)), "sway_hz": float(rng.uniform(0.15, 0.45)),
            "head_jitter": float(rng.uniform(0.01, 0.04)), "hand_jitter_m": float(rng.uniform(0.002, 0.008)),
        }
        style = {
            "wave": str(rng.choice(["forearm", "forearm", "wrist", "arm"])),
            "wave_hz": float(rng.uniform(1.3, 2.6)),
            "come": str(rng.choice(["palm_up", "forearm", "fingers"])),
            "come_hz": float(rng.uniform(1.0, 1.8)),
            "stop": str(rng.choice(["chest", "chest", "face", "low"])),
            "phone": str(rng.choice(["phone", "phone", "y_shape"])),
            "phone_other_hand": bool(rng.random() < 0.25),
            "scratch": str(rng.choice(["top", "side", "back"])),
            "scratch_hz": float(rng.uniform(2.5, 4.5)),
            "occupied": str(rng.choice(["typing", "typing", "one_hand"])),
            "salute": str(rng.choice(["crisp", "casual"])),
            "handshake_height": float(rng.uniform(-0.04, 0.06)),
            "thumbs": str(rng.choice(["one", "one", "one", "two"])),
        }
        shirt_hsv = (rng.random(), rng.uniform(0.15, 0.8), rng.uniform(0.25, 0.9))
        appearance = {
            "skin": _colour(_SKIN[rng.integers(len(_SKIN))], rng),
            "shirt": _colour(np.array(_hsv_to_rgb(*shirt_hsv)), rng),
            "trousers": _colour(_TROUSERS[rng.integers(len(_TROUSERS))], rng),
            "hair": _colour(_HAIR[rng.integers(len(_HAIR))], rng),
        }
        # Later additions draw last, so that earlier traits of every participant stay as they were.
        if rng.random() < 0.2:
            posture["rest_arms"] = "arms_crossed"
        style["stop_hands"] = 2 if rng.random() < 0.2 else 1
        # Personal gesture space: some people gesture further out, higher or wider than others.
        style["space_bias"] = [round(float(b), 4) for b in rng.normal(0.0, [0.04, 0.03, 0.04])]
        if rng.random() < 0.2:
            style["wave"] = "low"                 # a casual wave at shoulder height
        style["thumbs_height"] = "shoulder" if rng.random() < 0.25 else "chest"
        if rng.random() < 0.12 and posture["rest_arms"] != "arms_crossed":
            posture["rest_arms"] = "hands_on_hips"
        return cls(
            participant_id=participant_id, pool=pool, seed=int(seed), stature_m=stature,
            handedness=handedness or drawn_hand,
            tempo=float(np.exp(rng.normal(0.0, 0.13))), amplitude=float(np.exp(rng.normal(0.0, 0.12))),
            proportions=proportions, posture=posture, micro=micro, style=style, appearance=appearance,
        )


def _colour(rgb: np.ndarray, rng: np.random.Generator) -> list[float]:
    return [round(float(c), 4) for c in np.clip(rgb + rng.normal(0.0, 0.02, 3), 0.0, 1.0)]


def _hsv_to_rgb(h: float, s: float, v: float) -> tuple[float, float, float]:
    i = int(h * 6.0) % 6
    f = h * 6.0 - int(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    return [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]


def make_pool(name: str, n: int | None = None) -> list[Participant]:
    """The participants of pool ``name`` ("lab" | "adapt" | "live" | "heldout"); ``n`` overrides the pool size."""
    if name not in POOL_SIZES:
        raise ValueError(f"unknown participant pool {name!r}; known: {', '.join(POOL_SIZES)}")
    count = POOL_SIZES[name] if n is None else int(n)
    if not 1 <= count <= _POOL_CAPACITY:
        raise ValueError(f"pool size must be in 1..{_POOL_CAPACITY}, got {n!r}")
    return [
        Participant.sample(f"{name}{i + 1:02d}", name, _POOL_SEED_BASE[name] + i,
                           handedness="left" if i in _LEFT_HANDED[name] else "right")
        for i in range(count)
    ]
