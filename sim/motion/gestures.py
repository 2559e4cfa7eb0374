"""The 10 social gestures as kinematic performances: idle lead-in, onset, stroke, hold, retraction, idle tail.

``perform(participant, gesture, take)`` is a pure function of the participant's seed, the gesture
and the take number. Each gesture has its defining configuration (docs/protocols.md) and
varies with the participant's style, tempo, amplitude and handedness and from take to take.
Targets are authored in the chest frame (origin at the neck base) in units of the participant's
arm length L, so the motion scales with the body. ``m`` is the acting side's lateral sign
(+1 left arm, -1 right arm): ``m * y`` points outward from the body.

The look-alike groups stay close on purpose: phone call, scratch head and salute all bring one
hand to the head with the elbow raised; come and wave both raise a hand and oscillate; stop,
handshake and thumbs up all extend one arm forward.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from sg.core.types import ALL_CLASSES
from sim.motion import face
from sim.motion.hand import SHAPES
from sim.motion.human import LEFT, RIGHT, SIDE_SIGN, Body, Pose, head_in_chest
from sim.motion.participants import Participant
from sim.motion.recording import Recording
from sim.motion.signals import bump, envelope, oscillation, ramp, smooth_noise
from sim.motion.transitions import idle_layer, make_recording, rest_arm, take_rng

GESTURES: tuple[str, ...] = ALL_CLASSES
GESTURE_SECONDS = (2.0, 4.0)   # onset + stroke + hold + retraction


class GestureError(ValueError):
    """An unknown gesture name or an impossible take request."""


@dataclass(frozen=True)
class Timing:
    """Phase boundaries of one performance, seconds from the start of the recording."""

    onset: float        # the hand starts to move
    stroke: float       # onset done: the defining configuration is reached, strokes begin
    hold: float         # strokes done, the configuration is held
    retraction: float   # the hand starts back to rest
    end: float          # back at rest


@dataclass
class _Take:
    """Everything a gesture needs while it is being laid onto the idle pose."""

    participant: Participant
    body: Body
    pose: Pose
    t: np.ndarray
    rng: np.random.Generator
    timing: Timing
    side: int
    amplitude: float
    tempo: float
    style: dict
    effort: float = 1.0     # < 1: a half-hearted take, smaller and closer to the body

    @property
    def m(self) -> float:
        """Outward lateral sign of the acting arm."""
        return SIDE_SIGN[self.side]

    @property
    def arm(self) -> float:
        """Arm length L, the authoring unit."""
        return self.body.arm_length

    @property
    def env(self) -> np.ndarray:
        """0 at rest, 1 from stroke to retraction, eased through onset and retraction."""
        return envelope(self.t, (self.timing.onset, self.timing.stroke), (self.timing.retraction, self.timing.end))

    def from_shoulder(self, side: int, offset_in_l: np.ndarray) -> np.ndarray:
        """Chest-frame point at ``offset_in_l`` (units of arm length) from the shoulder, in this person's gesture space."""
        forward, outward, up = self.style["space_bias"]
        bias = np.array([forward, SIDE_SIGN[side] * outward, up])
        # Low effort pulls the hand toward a forearm-forward position at the waist.
        neutral = np.array([0.35, 0.0, -0.55])
        offset = neutral + self.effort * (np.asarray(offset_in_l, dtype=np.float64) - neutral)
        return self.body.shoulder_in_chest(side) + self.arm * (offset + bias)

    def jitter(self, scale: float, size: int = 3) -> np.ndarray:
        """A per-take random offset (standard deviation ``scale``)."""
        return self.rng.normal(0.0, scale, size)

    def set_arm(self, side: int, *, env: np.ndarray | None = None, target=None, along=None, palm=None,
                fingers=None, swivel=None, follow: float = 0.0, anchor: int | None = None, via=None) -> None:
        """Blend one arm from its rest values to the given ones by ``env`` (default: the main envelope)."""
        e = self.env if env is None else env
        p = self.pose
        if target is not None:
            target = np.broadcast_to(np.asarray(target, dtype=np.float64), p.wrist_target[:, side].shape)
            via = np.zeros(3) if via is None else np.asarray(via, dtype=np.float64)
            if p.wrist_target[0, side, 0] < 0.0:   # hands behind the back come round the side, not through the body
                via = via + self.arm * np.array([0.0, SIDE_SIGN[side] * 0.3, 0.0])
            path = target + bump(e)[:, None] * via
            # A held hand is never perfectly still: slow drift of a few millimetres.
            drift = 0.5 * self.participant.micro["hand_jitter_m"] * np.stack([smooth_noise(self.rng, self.t, 0.8) for _ in range(3)], -1)
            p.wrist_target[:, side] = _blend(p.wrist_target[:, side], path + drift, e)
        # Nobody holds the hand at exactly the same angle twice.
        if along is not None:
            along = np.asarray(along, dtype=np.float64) + self.rng.normal(0.0, 0.1, 3)
            p.hand_dir[:, side] = _blend(p.hand_dir[:, side], np.broadcast_to(along, p.hand_dir[:, side].shape), e)
        if palm is not None:
            palm = np.asarray(palm, dtype=np.float64) + self.rng.normal(0.0, 0.1, 3)
            p.palm_normal[:, side] = _blend(p.palm_normal[:, side], np.broadcast_to(palm, p.palm_normal[:, side].shape), e)
        if fingers is not None:
            p.fingers[:, side] = _blend(p.fingers[:, side], np.broadcast_to(fingers, p.fingers[:, side].shape), e)
        if swivel is not None:
            p.swivel[:, side] = _blend(p.swivel[:, side], np.broadcast_to(swivel, e.shape), e)
        p.hand_follow[:, side] = _blend(p.hand_follow[:, side], np.full(e.shape, follow), e)
        if anchor is not None:
            p.anchor[side] = anchor
            p.anchor_weight[:, side] = _blend(p.anchor_weight[:, side], np.ones(e.shape), e)

    def release_other_arm(self) -> None:
        """Let the idle arm hang during the gesture if the participant rests with clasped hands."""
        if self.participant.posture["rest_arms"] == "hang":
            return
        other = 1 - self.side
        target, along, palm, _ = rest_arm(self.body, "hang", other)
        wide = envelope(self.t, (self.timing.onset - 0.1, self.timing.stroke), (self.timing.retraction, self.timing.end + 0.1))
        self.set_arm(other, env=wide, target=target, along=along, palm=palm, follow=1.0)

    def add_head(self, roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0, env: np.ndarray | None = None) -> None:
        """Add a head rotation (radians) blended in by ``env``."""
        e = self.env if env is None else env
        self.pose.head_rpy += e[:, None] * np.array([roll, pitch, yaw])

    def lean(self, pitch: float = 0.0, roll: float = 0.0, yaw: float = 0.0) -> None:
        """The trunk joins in: add a spine rotation (radians) blended in by the main envelope."""
        self.pose.spine_rpy += self.env[:, None] * np.array([roll, pitch, yaw])

    def shrug(self, side: int, angle: float) -> None:
        """Raise one shoulder girdle (a raised arm lifts the clavicle)."""
        self.pose.clavicle[:, side] += self.env * angle

    def head_point(self, point: np.ndarray) -> np.ndarray:
        """(T, 3) chest-frame position of a head-frame point (1.75 m head units), after head motion."""
        return head_in_chest(self.body, self.pose, point)

    def stroke_osc(self, hz: float, cycles: float, phase: float = 0.0) -> np.ndarray:
        """Oscillation during the stroke phase."""
        return oscillation(self.t, self.timing.stroke, hz, cycles, phase)


def _blend(a: np.ndarray, b: np.ndarray, e: np.ndarray) -> np.ndarray:
    w = e.reshape(e.shape + (1,) * (a.ndim - e.ndim))
    return a * (1.0 - w) + b * w


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _mirror_y(point: np.ndarray, m: float) -> np.ndarray:
    """A right-side head point moved to the side with outward sign ``m``."""
    return np.array([point[0], -m * point[1], point[2]])


# --- the gestures ------------------------------------------------------------------------------
# Each gesture: durations(take_params) -> (onset, stroke, hold, retraction) and apply(_Take).


def _d(rng: np.random.Generator, tempo: float, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi) / tempo)


def _wave_durations(p: Participant, rng, tempo):
    hz = float(np.clip(p.style["wave_hz"] * rng.uniform(0.9, 1.1) * tempo ** 0.5, 1.1, 2.9))
    cycles = rng.uniform(2.5, 5.0)
    return _d(rng, tempo, 0.45, 0.7), cycles / hz, _d(rng, tempo, 0.05, 0.25), _d(rng, tempo, 0.45, 0.7), {"hz": hz, "cycles": cycles}


def _wave(k: _Take) -> None:
    m, amp, style = k.m, k.amplitude, k.style["wave"]
    base, sway, tilt = {
        "forearm": ([0.25, 0.35, 0.55], 0.13, 0.35),
        "arm": ([0.20, 0.40, 0.80], 0.20, 0.25),
        "wrist": ([0.32, 0.25, 0.42], 0.035, 0.65),
        "low": ([0.45, 0.22, 0.28], 0.09, 0.45),
    }[style]
    offset = np.array([base[0], m * base[1], base[2] + 0.25 * (amp - 1.0)]) + k.jitter(0.04)
    osc = k.stroke_osc(k.style["hz"], k.style["cycles"])
    target = k.from_shoulder(k.side, offset)[None, :] + k.arm * np.stack(
        [np.zeros_like(osc), m * sway * amp * osc, -0.05 * amp * osc ** 2], -1)
    along = np.stack([np.full_like(osc, 0.05), m * (0.1 + np.tan(tilt * amp * osc)), np.ones_like(osc)], -1)
    spread = float(k.rng.uniform(0.0, 1.0))
    fingers = SHAPES["open"] * (1 - spread) + SHAPES["spread"] * spread
    k.set_arm(k.side, target=target, along=along, palm=[1.0, -m * 0.15, 0.0], fingers=fingers,
              swivel=k.rng.uniform(0.9, 1.3), via=k.arm * np.array([0.15, m * 0.1, 0.0]))
    k.release_other_arm()
    k.add_head(yaw=-m * k.rng.uniform(0.0, 0.08))
    k.lean(roll=m * k.rng.uniform(0.0, 0.05), yaw=-m * k.rng.uniform(0.0, 0.06))
    k.pose.spine_rpy[:, 0] += 0.012 * amp * m * osc          # the trunk rocks a little with each swing
    k.shrug(k.side, k.rng.uniform(0.05, 0.2))


def _come_durations(p: Participant, rng, tempo):
    hz = p.style["come_hz"] * rng.uniform(0.9, 1.1) * tempo ** 0.5
    cycles = rng.uniform(2.0, 4.0)
    return _d(rng, tempo, 0.45, 0.7), cycles / hz, _d(rng, tempo, 0.1, 0.3), _d(rng, tempo, 0.45, 0.7), {"hz": hz, "cycles": cycles}


def _come(k: _Take) -> None:
    m, amp, style = k.m, k.amplitude, k.style["come"]
    # Curl signal 0 (open) -> 1 (pulled in), repeated through the stroke.
    curl = 0.5 * (1.0 - np.cos(2.0 * np.pi * k.style["hz"] * (k.t - k.timing.stroke)))
    curl *= (k.t >= k.timing.stroke) & (k.t <= k.timing.stroke + k.style["cycles"] / k.style["hz"])
    c = curl[:, None]
    if style == "forearm":
        offset = np.array([0.45, m * 0.12, 0.05 + 0.15 * (amp - 1.0)]) + k.jitter(0.04)
        target = k.from_shoulder(k.side, offset) + k.arm * c * np.array([-0.18 * amp, 0.0, -0.04])
        along = np.stack([0.3 - 0.9 * curl, np.zeros_like(curl), np.ones_like(curl)], -1)
        fingers = SHAPES["open"] + (SHAPES["beckon_in"] - SHAPES["open"]) * 0.5 * c
        palm, swivel = [-1.0, -m * 0.2, 0.0], k.rng.uniform(0.5, 0.9)
    elif style == "palm_up":
        offset = np.array([0.55, -m * 0.05, -0.42 + 0.1 * (amp - 1.0)]) + k.jitter(0.04)
        target = k.from_shoulder(k.side, offset) + k.arm * c * np.array([-0.07 * amp, 0.0, 0.02])
        along = np.stack([np.ones_like(curl), np.full_like(curl, -m * 0.1), 0.1 + 0.6 * curl], -1)
        fingers = SHAPES["open"] + (SHAPES["beckon_in"] - SHAPES["open"]) * c
        palm, swivel = [0.0, m * 0.2, 1.0], k.rng.uniform(0.15, 0.4)
    else:  # "fingers": only the index finger beckons, palm up, hand at chest height
        offset = np.array([0.5, -m * 0.05, -0.3 + 0.1 * (amp - 1.0)]) + k.jitter(0.04)
        target = k.from_shoulder(k.side, offset) + k.arm * c * np.array([-0.03, 0.0, 0.0])
        along = np.stack([np.ones_like(curl), np.full_like(curl, -m * 0.1), 0.25 + 0.2 * curl], -1)
        extended = SHAPES["fist"].copy()
        extended[4:8] = np.radians([0.0, 8.0, 10.0, 5.0])
        curled = SHAPES["fist"].copy()
        curled[4:8] = np.radians([0.0, 55.0, 95.0, 60.0])
        fingers = extended + (curled - extended) * c
        palm, swivel = [0.0, m * 0.2, 1.0], k.rng.uniform(0.2, 0.5)
    k.set_arm(k.side, target=target, along=along, palm=palm, fingers=fingers, swivel=swivel,
              via=k.arm * np.array([0.1, m * 0.05, 0.0]))
    k.release_other_arm()
    k.add_head(pitch=k.rng.uniform(-0.04, 0.04))


def _stop_durations(p: Participant, rng, tempo):
    return _d(rng, tempo, 0.3, 0.5), _d(rng, tempo, 0.15, 0.3), _d(rng, tempo, 1.0, 2.2), _d(rng, tempo, 0.4, 0.65), {}


def _stop(k: _Take) -> None:
    amp = k.amplitude
    height = {"chest": -0.05, "face": 0.35, "low": -0.3}[k.style["stop"]] + float(k.rng.normal(0, 0.05))
    reach = float(np.clip(0.88 + 0.15 * (amp - 1.0) + k.rng.normal(0, 0.04), 0.72, 0.97))
    push = bump(ramp(k.t, k.timing.stroke, k.timing.hold))[:, None]
    spread = float(k.rng.uniform(0.0, 0.5))
    fingers = SHAPES["open"] * (1 - spread) + SHAPES["spread"] * spread
    both = k.style["stop_hands"] == 2     # some people hold up both palms
    for side in ((LEFT, RIGHT) if both else (k.side,)):
        m = SIDE_SIGN[side]
        direction = _unit([0.95, -m * (0.25 if both else 0.15) + k.rng.normal(0, 0.05), height])
        target = k.from_shoulder(side, reach * direction) + k.arm * push * np.array([0.04, 0.0, 0.0])
        k.set_arm(side, target=target, along=[-0.1 + k.rng.normal(0, 0.08), -m * 0.05, 1.0], palm=[1.0, 0.0, 0.0],
                  fingers=fingers, swivel=k.rng.uniform(0.1, 0.4))
    if not both:
        k.release_other_arm()
    k.add_head(pitch=-k.rng.uniform(0.0, 0.05))
    k.lean(pitch=k.rng.uniform(-0.02, 0.05), yaw=0.0 if both else -k.m * k.rng.uniform(0.0, 0.08))


def _handshake_durations(p: Participant, rng, tempo):
    return _d(rng, tempo, 0.5, 0.8), _d(rng, tempo, 0.2, 0.5), _d(rng, tempo, 0.9, 1.9), _d(rng, tempo, 0.45, 0.7), {"pump": bool(rng.random() < 0.4)}


def _handshake(k: _Take) -> None:
    m, amp = k.m, k.amplitude
    offset = np.array([0.66 + 0.08 * (amp - 1.0), -m * 0.10, -0.60 + k.style["handshake_height"]]) + k.jitter(0.03)
    target = k.from_shoulder(k.side, offset)
    if k.style["pump"]:
        target = target + k.arm * 0.03 * k.stroke_osc(2.0, 2.0)[:, None] * np.array([0.0, 0.0, 1.0])
    k.set_arm(k.side, target=target, along=[1.0, -m * 0.1, -0.3], palm=[0.0, -m, 0.2], fingers=SHAPES["handshake"],
              swivel=k.rng.uniform(0.05, 0.3), via=k.arm * np.array([0.05, m * 0.05, 0.0]))
    k.release_other_arm()
    k.lean(pitch=k.rng.uniform(0.0, 0.08), yaw=-m * k.rng.uniform(0.0, 0.1))


def _thumbs_durations(p: Participant, rng, tempo):
    return _d(rng, tempo, 0.4, 0.65), _d(rng, tempo, 0.25, 0.45), _d(rng, tempo, 0.9, 1.9), _d(rng, tempo, 0.4, 0.65), {}


def _thumbs_up(k: _Take) -> None:
    sides = (LEFT, RIGHT) if k.style["thumbs"] == "two" else (k.side,)
    pump = bump(ramp(k.t, k.timing.stroke, k.timing.hold))[:, None]
    height = -0.40 if k.style["thumbs_height"] == "chest" else -0.12
    offset = np.array([0.45 + 0.1 * (k.amplitude - 1.0), 0.18, height]) + k.jitter(0.05)
    for side in sides:
        m = SIDE_SIGN[side]
        target = k.from_shoulder(side, offset * np.array([1.0, -m, 1.0])) + k.arm * pump * np.array([0.06, 0.0, 0.03])
        k.set_arm(side, target=target, along=[1.0, -m * 0.25, 0.1], palm=[0.0, -m, 0.0], fingers=SHAPES["thumbs_up"],
                  swivel=k.rng.uniform(0.2, 0.5))
    if len(sides) == 1:
        k.release_other_arm()
    k.add_head(pitch=-k.rng.uniform(0.0, 0.05))


def _phone_durations(p: Participant, rng, tempo):
    return _d(rng, tempo, 0.6, 0.9), _d(rng, tempo, 1.4, 2.4), 0.0, _d(rng, tempo, 0.5, 0.8), {}


def _phone_call(k: _Take) -> None:
    m = k.m
    k.add_head(roll=-m * k.rng.uniform(0.03, 0.12), pitch=k.rng.uniform(0.0, 0.12))
    k.pose.head_rpy[:, 1] += 0.03 * k.env * np.sin(2 * np.pi * 0.6 * k.t)  # small nods while talking
    k.shrug(k.side, k.rng.uniform(0.0, 0.12))
    ear = face.LEFT_EAR if m > 0 else face.RIGHT_EAR
    if k.style["phone"] == "y_shape":
        point, anchor, fingers = ear + np.array([0.015, m * 0.012, 0.0]), 4, SHAPES["phone_y"]
        along, palm = [0.8, 0.0, 0.5], [0.3, -m, 0.0]
    else:
        point, anchor, fingers = ear + np.array([0.025, m * 0.04, -0.03]), 9, SHAPES["grip_phone"]
        along, palm = [-0.2, -m * 0.15, 1.0], [0.1, -m, 0.0]
    target = k.head_point(point + k.jitter(0.008))
    k.set_arm(k.side, target=target, along=along, palm=palm, fingers=fingers, anchor=anchor,
              swivel=k.rng.uniform(0.4, 0.8), via=k.arm * np.array([0.2, m * 0.1, 0.0]))
    k.release_other_arm()


def _scratch_durations(p: Participant, rng, tempo):
    hz = p.style["scratch_hz"] * rng.uniform(0.9, 1.1)
    return _d(rng, tempo, 0.55, 0.8), _d(rng, tempo, 1.2, 2.2), _d(rng, tempo, 0.0, 0.2), _d(rng, tempo, 0.5, 0.8), {"hz": hz}


def _scratch_head(k: _Take) -> None:
    m = k.m
    spot = k.style["scratch"]
    k.add_head(roll=m * k.rng.uniform(0.0, 0.1), pitch=k.rng.uniform(0.03, 0.15))
    k.shrug(k.side, k.rng.uniform(0.05, 0.2))
    point, along, palm = {
        "top": (np.array([-0.01, 0.045, 0.225]), [0.1, -1.0, 0.3], [0.0, -0.3, -1.0]),
        "side": (np.array([-0.005, 0.082, 0.15]), [-0.1, 0.0, 1.0], [0.0, -1.0, -0.2]),
        "back": (np.array([-0.095, 0.03, 0.16]), [0.0, -0.3, 1.0], [1.0, 0.0, -0.3]),
    }[spot]
    point = np.array([point[0], m * point[1], point[2]])
    outward = _unit(point - np.array([0.0, 0.0, 0.1]))
    along = np.array([along[0], m * along[1], along[2]])
    palm = np.array([palm[0], m * palm[1], palm[2]])
    scratch = 0.5 * (1.0 - np.cos(2.0 * np.pi * k.style["hz"] * (k.t - k.timing.stroke)))
    scratch *= (k.t >= k.timing.stroke) & (k.t <= k.timing.retraction)
    rub = k.arm * 0.02 * np.sin(2.0 * np.pi * k.style["hz"] * (k.t - k.timing.stroke))
    target = k.head_point(point + 0.012 * outward + k.jitter(0.01)) + (scratch > 0)[:, None] * rub[:, None] * np.array([1.0, 0.0, 0.0])
    fingers = SHAPES["claw"] + (SHAPES["relaxed"] - SHAPES["claw"]) * 0.7 * scratch[:, None]
    k.set_arm(k.side, target=target, along=along, palm=palm, fingers=fingers, anchor=12,
              swivel=k.rng.uniform(0.6, 1.0), via=k.arm * np.array([0.15, m * 0.15, 0.0]))
    k.release_other_arm()


def _salute_durations(p: Participant, rng, tempo):
    if p.style["salute"] == "crisp":
        return _d(rng, tempo, 0.3, 0.45), _d(rng, tempo, 0.1, 0.2), _d(rng, tempo, 1.0, 1.9), _d(rng, tempo, 0.3, 0.45), {}
    return _d(rng, tempo, 0.45, 0.65), _d(rng, tempo, 0.1, 0.2), _d(rng, tempo, 0.8, 1.6), _d(rng, tempo, 0.45, 0.6), {}


def _salute(k: _Take) -> None:
    m = k.m
    if k.style["salute"] == "crisp":
        point = _mirror_y(face.BROW_RIGHT, m) + np.array([0.015, 0.0, 0.005])
        along, palm, swivel = [0.35, -m * 0.75, 0.5], [0.15, -m * 0.35, -1.0], k.rng.uniform(0.7, 1.0)
    else:
        point = _mirror_y(face.TEMPLE_RIGHT, m) + np.array([0.02, 0.0, 0.0])
        along, palm, swivel = [0.6, -m * 0.7, 0.3], [0.4, -m * 0.3, -0.8], k.rng.uniform(0.7, 1.0)
    k.add_head(pitch=-k.rng.uniform(0.0, 0.06))
    k.lean(pitch=-k.rng.uniform(0.0, 0.04))
    k.shrug(k.side, k.rng.uniform(0.05, 0.15))
    target = k.head_point(point + k.jitter(0.008))
    k.set_arm(k.side, target=target, along=along, palm=palm, fingers=SHAPES["flat"], anchor=8, swivel=swivel,
              via=k.arm * np.array([0.15, m * 0.2, 0.0]))
    k.release_other_arm()


def _occupied_durations(p: Participant, rng, tempo):
    return _d(rng, tempo, 0.6, 0.9), _d(rng, tempo, 1.5, 2.4), 0.0, _d(rng, tempo, 0.5, 0.8), {}


def _occupied(k: _Take) -> None:
    k.add_head(pitch=k.rng.uniform(0.35, 0.6), yaw=k.rng.normal(0.0, 0.05))
    k.pose.spine_rpy[:, 1] += k.env * k.rng.uniform(0.02, 0.08)
    phone = np.array([0.45, 0.0, -0.53]) + k.jitter(0.04)
    typing = smooth_noise(k.rng, k.t, 3.5) * ((k.t >= k.timing.stroke) & (k.t <= k.timing.retraction))
    two_handed = k.style["occupied"] == "typing"
    for side in (LEFT, RIGHT):
        m = SIDE_SIGN[side]
        fingers = np.tile(SHAPES["type"], (k.t.shape[0], 1))
        if two_handed or side == k.side:
            offset = phone + np.array([0.0, m * (0.11 if two_handed else 0.06), 0.0])
            fingers[:, 2] += 0.25 * (typing if side == LEFT else -typing) * two_handed
            fingers[:, 3] += 0.2 * (typing if side == LEFT else -typing) * two_handed
            along, palm = [0.55, -m * 0.45, 0.7], [-0.3, -m * 0.7, 0.6]
        else:  # the free hand scrolls with the index finger over the phone
            offset = phone + np.array([-0.02, -m * 0.02, 0.12])
            fingers[:] = SHAPES["fist"]
            fingers[:, 4:8] = np.radians([0.0, 10.0, 15.0, 5.0])
            fingers[:, 5] += 0.25 * typing
            along, palm = [0.6, -m * 0.6, -0.3], [0.0, 0.0, -1.0]
        target = np.array([0.0, 0.0, k.body.shoulder_in_chest(side)[2]]) + k.arm * offset
        k.set_arm(side, target=target, along=along, palm=palm, fingers=fingers, swivel=k.rng.uniform(0.05, 0.3),
                  via=k.arm * np.array([0.1, m * 0.05, 0.0]))


def _idle_durations(p: Participant, rng, tempo):
    return 0.0, float(rng.uniform(2.2, 3.6)), 0.0, 0.0, {}


def _idle(k: _Take) -> None:
    # Now and then a glance aside and back; facing the robot otherwise.
    if k.rng.random() < 0.4:
        at = k.rng.uniform(k.timing.stroke, max(k.timing.stroke, k.timing.retraction - 1.2))
        glance = envelope(k.t, (at, at + 0.4), (at + 0.8, at + 1.2))
        k.add_head(yaw=k.rng.choice([-1.0, 1.0]) * k.rng.uniform(0.1, 0.25), env=glance)


# The hand-held prop each gesture is performed with (a phone at the ear or in both hands).
HAND_PROPS: dict[str, str] = {"phone_call": "phone", "occupied": "phone"}


@dataclass(frozen=True)
class _Spec:
    durations: Callable
    apply: Callable
    side: str   # "dominant" | "right" (conventionally right-handed gestures)
    min_effort: float = 0.6   # how half-hearted a take may get and still be this gesture


_SPECS: dict[str, _Spec] = {
    "come": _Spec(_come_durations, _come, "dominant"),
    "wave": _Spec(_wave_durations, _wave, "dominant", min_effort=0.88),
    "stop": _Spec(_stop_durations, _stop, "dominant"),
    "phone_call": _Spec(_phone_durations, _phone_call, "dominant"),
    "occupied": _Spec(_occupied_durations, _occupied, "dominant"),
    "idle": _Spec(_idle_durations, _idle, "dominant"),
    "scratch_head": _Spec(_scratch_durations, _scratch_head, "dominant"),
    "handshake": _Spec(_handshake_durations, _handshake, "right", min_effort=0.88),
    "salute": _Spec(_salute_durations, _salute, "right"),
    "thumbs_up": _Spec(_thumbs_durations, _thumbs_up, "dominant"),
}


def _fit_total(durations: list[float], rng: np.random.Generator) -> list[float]:
    """Stretch or squeeze stroke and hold so the whole gesture lasts 2-4 s."""
    lo, hi = GESTURE_SECONDS
    total = sum(durations)
    goal = float(np.clip(total, lo + rng.uniform(0.0, 0.2), hi - rng.uniform(0.0, 0.2)))
    if abs(goal - total) < 1e-9:
        return durations
    onset, stroke, hold, retraction = durations
    core = stroke + hold
    scale = max(goal - onset - retraction, 0.2) / max(core, 1e-6)
    return [onset, stroke * scale, hold * scale, retraction]


def perform(participant: Participant, gesture: str, take: int, *, lead_in_s: float = 1.0, tail_s: float = 1.0,
            fps: float = 30.0, sustain_s: float = 0.0, jitter_lead_in: bool = True) -> Recording:
    """One take of ``gesture``: idle lead-in (jittered), onset, stroke, hold, retraction, idle tail.

    ``sustain_s`` keeps the gesture going that much longer (stroke and hold stretched, whole
    repetitions kept), as people do when the robot does not react; 0 is the lab take.
    ``jitter_lead_in=False`` keeps the lead-in at exactly ``lead_in_s`` (a trial draws its own).
    The metadata declares the hand-held prop the take is performed with (``"prop"``: ``"phone"``
    or ``"none"``), so the scene shows what the performer held, never what the label says.
    """
    if gesture not in _SPECS:
        raise GestureError(f"unknown gesture {gesture!r}; known: {', '.join(GESTURES)}")
    if lead_in_s < 0 or tail_s < 0 or sustain_s < 0:
        raise GestureError(f"lead_in_s, tail_s and sustain_s must be >= 0, got {lead_in_s!r}, {tail_s!r}, {sustain_s!r}")
    rng = take_rng(participant, GESTURES.index(gesture), take)
    spec = _SPECS[gesture]
    tempo = participant.tempo * float(rng.uniform(0.9, 1.1))
    amplitude = participant.amplitude * float(rng.uniform(0.9, 1.1))
    onset, stroke, hold, retraction, extra = spec.durations(participant, rng, tempo)
    onset, stroke, hold, retraction = _fit_total([onset, stroke, hold, retraction], rng)
    if sustain_s > 0:   # after the fit: a sustained take may exceed the lab takes' 2-4 s
        scale = 1.0 + sustain_s / max(stroke + hold, 1e-6)
        stroke, hold = stroke * scale, hold * scale
    if "cycles" in extra and "hz" in extra:   # keep whole repetitions inside the fitted stroke
        extra["cycles"] = stroke * extra["hz"]
    jitter = float(rng.uniform(0.8, 1.25))   # drawn either way, so the rest of the take stays the same
    start = (lead_in_s * jitter if jitter_lead_in else lead_in_s) if lead_in_s > 0 else 0.0
    timing = Timing(start, start + onset, start + onset + stroke, start + onset + stroke + hold,
                    start + onset + stroke + hold + retraction)
    duration = timing.end + tail_s * float(rng.uniform(0.9, 1.2))
    t = np.arange(max(2, int(round(duration * fps)))) / fps
    body = participant.body()
    pose = idle_layer(participant, body, t, rng)
    side = participant.dominant if spec.side == "dominant" else RIGHT
    if gesture == "phone_call" and participant.style["phone_other_hand"]:
        side = 1 - side
    elif spec.side == "dominant" and rng.random() < 0.08:   # an occasional take with the other hand
        side = 1 - side
    # Most takes are performed fully; now and then one is half-hearted.
    lazy = rng.random() < 0.12
    low = spec.min_effort
    effort = float(rng.uniform(low, max(0.8, low + 0.05)) if lazy else np.clip(rng.normal(1.0, 0.04), 0.92, 1.05))
    take_state = _Take(participant, body, pose, t, rng, timing, side, amplitude * (0.8 if lazy else 1.0), tempo,
                       {**participant.style, **extra}, effort)
    spec.apply(take_state)
    phase_end = min(timing.retraction, t[-1])
    meta = {
        "take": int(take), "gesture": gesture, "side": "left" if side == LEFT else "right", "effort": round(effort, 4),
        "prop": HAND_PROPS.get(gesture, "none"),
        "segments": {name: [round(a, 4), round(b, 4)] for name, a, b in (
            ("onset", timing.onset, timing.stroke), ("stroke", timing.stroke, timing.hold),
            ("hold", timing.hold, timing.retraction), ("retraction", timing.retraction, timing.end))},
    }
    return make_recording(participant, body, pose, fps, gesture, [(timing.stroke, phase_end)], meta)
