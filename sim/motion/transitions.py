"""Standing idle (posture habits and micro-motion), turning in place and walking into place.

``idle_layer`` is the base every take is built on; ``idle``, ``turn`` and ``walk_in`` make
standalone "unlabeled" recordings the world can play before or between takes.
"""

from __future__ import annotations

import numpy as np

from sim.motion.hand import SHAPES
from sim.motion.human import LEFT, RIGHT, SIDE_SIGN, Body, Pose, forward_kinematics
from sim.motion.participants import Participant
from sim.motion.recording import UNLABELED, Recording
from sim.motion.signals import bump, ramp, smooth_noise

GENERATOR = "sim.motion/1"
_KIND_CODES = {"idle": 1001, "turn": 1002, "walk_in": 1003}


def take_rng(participant: Participant, kind: int, take: int) -> np.random.Generator:
    """The generator of one take: a pure function of participant seed, motion kind and take number."""
    return np.random.default_rng([participant.seed, kind, take])


def rest_arm(body: Body, habit: str, side: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(wrist target, hand direction, palm normal, hand_follow) of an arm at rest, chest frame."""
    h, m = body.stature, SIDE_SIGN[side]
    if habit == "clasp_front":
        return (np.array([0.085 * h, m * 0.022 * h, -(body.lumbar + body.thorax + body.upper_trunk) + 0.01 * h]),
                np.array([0.25, -m * 0.6, -0.75]), np.array([-0.6, -m * 0.8, 0.0]), 0.0)
    if habit == "clasp_back":
        return (np.array([-0.075 * h, m * 0.03 * h, -(body.lumbar + body.thorax + body.upper_trunk) + 0.02 * h]),
                np.array([-0.2, -m * 0.5, -0.8]), np.array([0.5, -m * 0.8, 0.0]), 0.0)
    if habit == "hands_on_hips":   # akimbo: hands on the iliac crest, elbows out
        return (np.array([0.01 * h, m * (body.hip_half + 0.045 * h), -(body.thorax + body.upper_trunk) + 0.02 * h]),
                np.array([0.6, -m * 0.3, -0.75]), np.array([0.0, -m, 0.3]), 0.0)
    if habit == "arms_crossed":   # forearms folded across the lower chest, the right one in front
        front = 0.02 * h if side == RIGHT else 0.0
        return (np.array([0.08 * h + front, -m * 0.072 * h, -0.165 * h + 0.5 * front]),
                np.array([0.15, -m, 0.15]), np.array([-0.8, 0.0, 0.3]), 0.3)
    shoulder = body.shoulder_in_chest(side)
    return (shoulder + np.array([0.035 * h, m * 0.028 * h, -0.955 * body.arm_length]),
            np.array([0.1, 0.0, -1.0]), np.array([-0.3, -m, 0.0]), 1.0)


def idle_layer(participant: Participant, body: Body, t: np.ndarray, rng: np.random.Generator) -> Pose:
    """Standing with the participant's posture habits plus breathing, sway, head and hand micro-motion."""
    posture, micro = participant.posture, participant.micro
    n = t.shape[0]
    stance_half = body.hip_half + 0.01 + posture["stance_extra"]
    pose = Pose.standing(body, n, stance_half=stance_half, toe_out=posture["toe_out"])
    breath = np.sin(2.0 * np.pi * micro["breath_hz"] * t + rng.uniform(0, 2 * np.pi))
    pose.spine_rpy[:, 1] = posture["slouch"] - 0.5 * micro["breath_depth"] * breath
    pose.clavicle[:] = posture["shoulder_elev"] + 0.6 * micro["breath_depth"] * breath[:, None]
    # Sway: slow pelvis drift, plus now and then a weight shift onto one leg (hip drops on the other).
    sway = micro["sway_m"]
    pose.pelvis_pos[:, 0] += sway * smooth_noise(rng, t, micro["sway_hz"])
    lateral = 1.3 * sway * smooth_noise(rng, t, micro["sway_hz"])
    if rng.random() < posture["weight_shift"]:
        shift_at = rng.uniform(0.0, max(t[-1], 0.1))
        lateral += rng.choice([-1.0, 1.0]) * rng.uniform(0.015, 0.03) * ramp(t, shift_at, shift_at + rng.uniform(0.8, 1.6))
    pose.pelvis_pos[:, 1] += lateral
    pose.pelvis_rpy[:, 0] = 1.5 * lateral          # pelvis tilts with the shift ...
    pose.spine_rpy[:, 0] = -1.3 * lateral          # ... and the trunk keeps the head above it
    jitter = micro["head_jitter"]
    pose.head_rpy[:, 0] = posture["head_roll"] + 0.6 * jitter * smooth_noise(rng, t, 0.5)
    pose.head_rpy[:, 1] = posture["head_pitch"] - 0.6 * posture["slouch"] + jitter * smooth_noise(rng, t, 0.5)
    pose.head_rpy[:, 2] = posture["head_yaw"] + 1.5 * jitter * smooth_noise(rng, t, 0.4)
    for side in (LEFT, RIGHT):
        target, along, palm, follow = rest_arm(body, posture["rest_arms"], side)
        wobble = micro["hand_jitter_m"] * np.stack([smooth_noise(rng, t, 0.6) for _ in range(3)], -1)
        pose.wrist_target[:, side] = target + wobble
        pose.hand_dir[:, side] = along
        pose.palm_normal[:, side] = palm
        pose.hand_follow[:, side] = follow
        pose.swivel[:, side] = 0.1 + 0.5 * posture["elbow_out"] + (1.0 if posture["rest_arms"] == "hands_on_hips" else 0.0)
        finger_noise = np.radians(3.0) * np.stack([smooth_noise(rng, t, 0.5, 3) for _ in range(20)], -1)
        pose.fingers[:, side] = SHAPES["relaxed"] + finger_noise
    return pose


def make_recording(participant: Participant, body: Body, pose: Pose, fps: float, label: str,
                   phases: list[tuple[float, float]], meta: dict) -> Recording:
    """Solve FK, put the origin on the floor between the feet at frame 0, and wrap as a Recording."""
    joints = forward_kinematics(body, pose)
    origin = 0.5 * (joints[0, 15] + joints[0, 16])
    joints[:, :, 0] -= origin[0]
    joints[:, :, 1] -= origin[1]
    full_meta = {"generator": GENERATOR, **participant.as_meta(), **meta}
    return Recording(
        joints=joints.astype(np.float32), fps=float(fps), label=label, participant=participant.participant_id,
        phases=np.asarray(phases, dtype=np.float32).reshape(-1, 2), meta=full_meta,
    )


def _frames(duration_s: float, fps: float) -> np.ndarray:
    return np.arange(max(1, int(round(duration_s * fps)))) / fps


def idle(participant: Participant, duration_s: float, take: int = 0, *, fps: float = 30.0) -> Recording:
    """An "unlabeled" recording of the participant standing idle for ``duration_s`` seconds."""
    body = participant.body()
    t = _frames(duration_s, fps)
    pose = idle_layer(participant, body, t, take_rng(participant, _KIND_CODES["idle"], take))
    return make_recording(participant, body, pose, fps, UNLABELED, [], {"take": take, "motion": "idle"})


def step_schedule(start: float, end: float, step_s: float, lead: int) -> list[tuple[int, float, float]]:
    """Alternating (foot, lift-off, touch-down) steps while the body moves, then a closing step."""
    steps: list[tuple[int, float, float]] = []
    side, t0 = lead, start
    while t0 < end:
        steps.append((side, t0, t0 + step_s))
        side, t0 = 1 - side, t0 + 0.5 * step_s + 0.05
    steps.append((side, t0, t0 + step_s))   # the closing step brings the feet side by side
    return steps


def _step_feet(pose: Pose, body: Body, t: np.ndarray, pelvis_xy: np.ndarray, yaw: np.ndarray,
               steps: list[tuple[int, float, float]], step_s: float, stance_half: float, toe_out: float,
               lift: float) -> None:
    """Place the feet by alternating steps toward where the pelvis will be (turning or walking)."""
    ideal = np.zeros((t.shape[0], 2, 3))
    for side in (LEFT, RIGHT):
        offset = SIDE_SIGN[side] * stance_half
        ideal[:, side, 0] = pelvis_xy[:, 0] - np.sin(yaw) * offset
        ideal[:, side, 1] = pelvis_xy[:, 1] + np.cos(yaw) * offset
        ideal[:, side, 2] = body.ankle_height
    fps = 1.0 / (t[1] - t[0]) if t.shape[0] > 1 else 30.0
    last = t.shape[0] - 1
    for side in (LEFT, RIGHT):
        planted = ideal[0, side].copy()
        planted_yaw = SIDE_SIGN[side] * toe_out
        pos = np.tile(planted, (t.shape[0], 1))
        foot_yaw = np.full(t.shape[0], planted_yaw)
        for step_side, a, b in steps:
            if step_side != side:
                continue
            land = min(int(round((b + 0.35 * step_s) * fps)), last)
            goal, goal_yaw = ideal[land, side], yaw[land] + SIDE_SIGN[side] * toe_out
            s = ramp(t, a, b)
            active = t >= a
            pos[active] = planted + (goal - planted) * s[active, None]
            # A short shuffle barely leaves the floor; a full stride lifts the foot fully.
            height = lift * float(np.clip(np.linalg.norm(goal[:2] - planted[:2]) / 0.15, 0.15, 1.0))
            pos[active, 2] += height * bump(s[active]) * (t[active] <= b)
            foot_yaw[active] = planted_yaw + (goal_yaw - planted_yaw) * s[active]
            planted, planted_yaw = goal.copy(), goal_yaw
        pose.ankle_target[:, side] = pos
        pose.foot_yaw[:, side] = foot_yaw


def turn(participant: Participant, angle_rad: float, take: int = 0, *, fps: float = 30.0,
         before_s: float = 0.4, after_s: float = 0.8) -> Recording:
    """An "unlabeled" recording turning in place by ``angle_rad`` (positive = to the left), stepping round."""
    rng = take_rng(participant, _KIND_CODES["turn"], take)
    body = participant.body()
    speed = rng.uniform(1.6, 2.4) * participant.tempo           # rad/s
    turn_s = max(0.6, abs(angle_rad) / speed)
    step_s = 0.42 / participant.tempo
    steps = step_schedule(before_s, before_s + turn_s, step_s, LEFT if angle_rad > 0 else RIGHT)
    t = _frames(steps[-1][2] + after_s, fps)
    pose = idle_layer(participant, body, t, rng)
    progress = ramp(t, before_s, before_s + turn_s)
    yaw = angle_rad * progress
    pose.pelvis_rpy[:, 2] = yaw
    # The head leads the turn by a fraction of a second.
    head_lead = angle_rad * (ramp(t, before_s - 0.15, before_s + turn_s - 0.2) - progress)
    pose.head_rpy[:, 2] += np.clip(head_lead, -0.5, 0.5)
    stance = body.hip_half + 0.01 + participant.posture["stance_extra"]
    _step_feet(pose, body, t, pose.pelvis_pos[:, :2], yaw, steps, step_s, stance, participant.posture["toe_out"], 0.04)
    meta = {"take": take, "motion": "turn", "angle_rad": float(angle_rad), "end_pose": _end_pose(angle_rad, 0.0, 0.0)}
    return make_recording(participant, body, pose, fps, UNLABELED, [], meta)


def walk_in(participant: Participant, distance_m: float, take: int = 0, *, fps: float = 30.0,
            turn_rad: float = 0.0, settle_s: float = 0.8) -> Recording:
    """An "unlabeled" recording walking ``distance_m`` forward (+x), then turning by ``turn_rad``, then settling.

    ``meta["end_pose"]`` gives where the participant ends (x, y, yaw between the feet) so the
    world can place the walk so that it ends where a take begins.
    """
    if distance_m <= 0.0:
        raise ValueError(f"walk_in distance_m must be positive, got {distance_m!r}")
    rng = take_rng(participant, _KIND_CODES["walk_in"], take)
    body = participant.body()
    speed = rng.uniform(0.95, 1.25) * participant.tempo * body.stature / 1.75
    accel_s = 0.6
    walk_s = distance_m / speed + accel_s
    turn_s = abs(turn_rad) / (2.0 * participant.tempo) if turn_rad else 0.0
    start = 0.3
    step_s = 0.55 / participant.tempo
    # Stepping stops when the pelvis does (turning on the spot needs its own steps).
    steps = step_schedule(start, start + walk_s - 0.5 * accel_s - 0.5 * step_s + turn_s, step_s, RIGHT)
    t = _frames(steps[-1][2] + settle_s, fps)
    pose = idle_layer(participant, body, t, rng)
    # Trapezoid speed profile: eased start and stop, the distance covered exactly.
    progress = ramp(t, start, start + walk_s)
    x = distance_m * (0.5 * progress + 0.5 * np.clip((t - start - 0.5 * accel_s) / (walk_s - accel_s), 0.0, 1.0))
    pose.pelvis_pos[:, 0] += x
    walking = ramp(t, start, start + 0.4) * (1.0 - ramp(t, start + walk_s - 0.4, start + walk_s))
    phase = 2.0 * np.pi * (t - start) / (2.0 * (0.5 * step_s + 0.05))
    pose.pelvis_pos[:, 2] += walking * (-0.015 + 0.012 * np.cos(2.0 * phase))
    pose.pelvis_pos[:, 1] += walking * 0.015 * np.sin(phase)
    pose.pelvis_rpy[:, 2] += walking * 0.06 * np.sin(phase)
    pose.spine_rpy[:, 2] -= walking * 0.09 * np.sin(phase)
    # Arms hang and swing opposite to the legs while walking, whatever the standing habit.
    arms = ramp(t, start - 0.2, start + 0.4) * (1.0 - ramp(t, start + walk_s, start + walk_s + 0.8))
    for side in (LEFT, RIGHT):
        hang, along, palm, _ = rest_arm(body, "hang", side)
        swing = walking * 0.09 * body.stature / 1.75 * np.sin(phase + (0.0 if side == LEFT else np.pi))
        w = arms[:, None]
        pose.wrist_target[:, side] = (1.0 - w) * pose.wrist_target[:, side] + w * hang
        pose.wrist_target[:, side, 0] += swing
        pose.hand_dir[:, side] = (1.0 - w) * pose.hand_dir[:, side] + w * along
        pose.palm_normal[:, side] = (1.0 - w) * pose.palm_normal[:, side] + w * palm
        pose.hand_follow[:, side] = np.maximum(pose.hand_follow[:, side], arms)
    yaw = turn_rad * ramp(t, start + walk_s, start + walk_s + max(turn_s, 1e-3)) if turn_rad else np.zeros_like(t)
    pose.pelvis_rpy[:, 2] += yaw
    stance = body.hip_half + 0.01 + participant.posture["stance_extra"]
    _step_feet(pose, body, t, pose.pelvis_pos[:, :2], yaw, steps, step_s, stance, participant.posture["toe_out"], 0.07)
    meta = {"take": take, "motion": "walk_in", "distance_m": float(distance_m), "turn_rad": float(turn_rad),
            "end_pose": _end_pose(turn_rad, distance_m, 0.0)}
    return make_recording(participant, body, pose, fps, UNLABELED, [], meta)


def _end_pose(yaw: float, x: float, y: float) -> dict:
    return {"x": round(float(x), 6), "y": round(float(y), 6), "yaw": round(float(yaw), 6)}
