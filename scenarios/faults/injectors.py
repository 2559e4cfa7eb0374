"""Fault injectors at the loop's edges, driven by the current trial's ``FaultPlan``.

One ``FaultHub`` holds the plan of the running trial and its clock; every wrapper consults it, and
does nothing for a fault the plan does not hold. The wrappers are built once per world (or replay)
and serve every trial, as the world itself does. Each fault draws from its own generator, seeded
from the plan, so the faults of a trial do not depend on each other's draws or on any other trial.

Camera-level faults (both modes): dropped and late frames, a frozen camera, a perception stall.
Component-level faults (the MuJoCo world): detector misses and ghosts, track switches, zero
keypoint confidence, depth dropouts and spikes. Odometry drift (both modes) wraps the robot's link.
Motion faults change the recording (the participant leaves or walks toward the robot) or add a
bystander who crosses between robot and participant.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from scenarios.faults.plan import FaultPlan, active
from sg.core.types import Detections, Frame

_STREAMS = {name: k for k, name in enumerate((
    "dropped_frames", "late_frames", "detector_misses", "ghost_detections", "depth_spike"))}


class FaultHub:
    """The running trial's plan, its start time on the loop's clock, and one generator per fault."""

    def __init__(self):
        self.plan = FaultPlan(0, ())
        self.t0 = 0.0
        self._rngs: dict[str, np.random.Generator] = {}

    def begin(self, plan: FaultPlan, t0: float) -> None:
        """Start a trial under ``plan``; its times count from ``t0`` (the loop clock at the trial's start)."""
        self.plan, self.t0 = plan, float(t0)
        self._rngs = {name: np.random.default_rng([plan.seed, k]) for name, k in _STREAMS.items()}

    def on(self, name: str) -> dict | None:
        """The fault's parameters when the plan holds it, else None."""
        return self.plan.params.get(name) if self.plan.has(name) else None

    def during(self, name: str, t: float) -> bool:
        """Whether fault ``name`` (one with a ``span``) is active at loop time ``t``."""
        p = self.on(name)
        return p is not None and active(p["span"], t - self.t0)

    def draw(self, name: str, probability_key: str = "p") -> bool:
        """One Bernoulli draw of fault ``name`` (its own stream); False when the plan lacks it."""
        p = self.on(name)
        return p is not None and bool(self._rngs[name].random() < float(p[probability_key]))


class FaultyCamera:
    """Drops, delays, freezes and stalls frames; ``frozen`` tells the memo wrappers a frame is a repeat."""

    def __init__(self, camera, hub: FaultHub, clock: Callable[[], float]):
        self.camera, self.hub, self.clock = camera, hub, clock
        self.frozen = False
        self._frozen_frame: Frame | None = None
        self._late: Frame | None = None

    def read(self) -> Frame:
        """The next frame, or TimeoutError when the fault loses it."""
        hub, now = self.hub, float(self.clock())
        if hub.during("perception_stall", now):
            self.frozen = False
            raise TimeoutError("perception stall (injected)")
        frame = self.camera.read()
        if self._late is not None:
            frame, self._late = self._late, None        # the late frame arrives; the one due now is lost
        elif hub.draw("late_frames"):
            self._late = frame
            raise TimeoutError("frame late (injected)")
        if hub.during("frozen_camera", frame.t):
            if self._frozen_frame is None:
                self._frozen_frame = frame
            self.frozen = True
            return dataclasses.replace(self._frozen_frame, t=frame.t, index=frame.index)
        self.frozen, self._frozen_frame = False, None
        if hub.draw("dropped_frames"):
            raise TimeoutError("frame dropped (injected)")
        return frame

    def close(self) -> None:
        """Close the wrapped camera."""
        self.camera.close()


class _Memo:
    """While the camera repeats a frozen frame, a component returns what it returned for that frame."""

    def __init__(self, camera: FaultyCamera):
        self._camera = camera
        self._cached = None

    def _remember(self, compute):
        if self._camera.frozen and self._cached is not None:
            return self._cached
        out = compute()
        self._cached = out
        return out


class FaultyDetector(_Memo):
    """Misses everyone for a span and at random; adds a ghost box; repeats itself on a frozen frame."""

    def __init__(self, detector, hub: FaultHub, camera: FaultyCamera):
        super().__init__(camera)
        self.detector, self.hub = detector, hub

    def detect(self, frame: Frame) -> Detections:
        """Detections of the frame, with the plan's faults."""
        dets = self._remember(lambda: self.detector.detect(frame))
        hub = self.hub
        if hub.during("detector_misses", frame.t) or hub.draw("detector_misses"):
            return Detections.empty()
        if hub.draw("ghost_detections"):
            w, h = frame.size
            x = float(hub.on("ghost_detections")["x"]) * w
            ghost = np.array([[x, 0.25 * h, x + 0.18 * w, 0.92 * h]], np.float32)
            return Detections(np.concatenate([dets.xyxy.reshape(-1, 4), ghost]),
                              np.concatenate([dets.score.reshape(-1), [0.9]]).astype(np.float32))
        return dets


class FaultyTracker:
    """Every track id jumps by 1000 from the plan's switch time on (an identity switch)."""

    def __init__(self, tracker, hub: FaultHub):
        self.tracker, self.hub = tracker, hub

    def update(self, detections: Detections, frame: Frame):
        """Tracks of the frame, renumbered after the switch."""
        tracks = self.tracker.update(detections, frame)
        p = self.hub.on("track_switch")
        if p is None or frame.t - self.hub.t0 < float(p["at_s"]):
            return tracks
        return [dataclasses.replace(t, track_id=t.track_id + 1000) for t in tracks]

    def reset(self) -> None:
        """Reset the wrapped tracker."""
        self.tracker.reset()


class FaultyPose(_Memo):
    """Zero keypoint confidence and depth dropouts for a span, depth spikes at random; frozen repeats."""

    def __init__(self, pose, hub: FaultHub, camera: FaultyCamera):
        super().__init__(camera)
        self.pose, self.hub = pose, hub

    def estimate(self, frame: Frame, tracks):
        """Poses of the tracks, with the plan's faults."""
        poses = self._remember(lambda: self.pose.estimate(frame, tracks))
        if len(poses) != len(tracks):   # a frozen repeat for another track list: compute afresh
            poses = self.pose.estimate(frame, tracks)
        hub, out = self.hub, []
        zero = hub.during("zero_confidence", frame.t)
        dropout = hub.during("depth_dropout", frame.t)
        for pose, track in zip(poses, tracks):
            pose = dataclasses.replace(pose, track_id=track.track_id)
            if zero:
                kp = np.array(pose.keypoints, np.float32)
                kp[:, 2] = 0.0
                pose = dataclasses.replace(pose, keypoints=kp)
            if dropout:
                pose = dataclasses.replace(pose, distance=math.nan)
            elif hub.draw("depth_spike") and math.isfinite(pose.distance):
                spiked = pose.distance + float(hub.on("depth_spike")["offset_m"])
                pose = dataclasses.replace(pose, distance=max(0.1, spiked))
            out.append(pose)
        return out


class DriftingLink:
    """The robot's link with odometry that drifts from the trial's start; everything else passes through."""

    def __init__(self, link, hub: FaultHub, clock: Callable[[], float]):
        self._link, self.hub, self.clock = link, hub, clock

    def odometry(self):
        """(x, y, yaw, speed) as the drifting odometry reports them."""
        x, y, yaw, speed = self._link.odometry()
        p = self.hub.on("odometry_drift")
        if p is None:
            return x, y, yaw, speed
        dt = max(0.0, float(self.clock()) - self.hub.t0)
        d = float(p["xy_m_per_s"]) * dt
        return x + d * math.cos(0.7), y + d * math.sin(0.7), yaw + float(p["yaw_rad_per_s"]) * dt, speed

    def __getattr__(self, name):
        return getattr(self._link, name)


# --- motion faults (the MuJoCo world): new recordings -------------------------------------------------


def _padded(recording, until_s: float):
    """The recording held at its last frame until ``until_s`` (so a motion can go on after it ends)."""
    n_more = int(math.ceil(max(0.0, until_s - recording.duration) * recording.fps))
    if n_more == 0:
        return recording
    joints = np.concatenate([recording.joints, np.repeat(recording.joints[-1:], n_more, axis=0)])
    return dataclasses.replace(recording, joints=joints)


def _translated(recording, axis: int, start_s: float, speed: float, duration_s: float):
    rec = _padded(recording, start_s + duration_s + 1.0)
    t = np.arange(rec.num_frames) / rec.fps
    joints = np.array(rec.joints, np.float32)
    joints[:, :, axis] += (speed * np.clip(t - start_s, 0.0, duration_s))[:, None].astype(np.float32)
    return dataclasses.replace(rec, joints=joints)


def person_leaving(recording, plan: FaultPlan, stroke: tuple[float, float]):
    """The participant walks off sideways from the middle of the stroke."""
    p = plan.params["person_leaves"]
    return _translated(recording, 1, 0.5 * (stroke[0] + stroke[1]), p["side"] * p["speed_m_s"], 4.0)


def person_approaching(recording, plan: FaultPlan, stroke: tuple[float, float]):
    """The participant walks toward the robot (+x of the participant frame) after the stroke."""
    p = plan.params["person_approaches"]
    return _translated(recording, 0, max(0.0, stroke[1] + p["after_stroke_s"]), p["speed_m_s"], p["walk_s"])


def crossing_bystander(plan: FaultPlan, participant, duration_s: float, participant_distance_m: float):
    """A second person who walks across between the robot and the participant (a ``sim.world.PersonSpec``).

    They face sideways (their +x is across the robot's view) and walk 4 m, from 2 m on one side of
    the robot's axis to 2 m on the other, at least 0.5 m nearer the robot than the participant.
    """
    from sim.motion.transitions import idle
    from sim.world import PersonSpec

    p = plan.params["crossing_person"]
    walk_s = 4.0 / p["speed_m_s"]
    rec = idle(participant, max(duration_s, p["start_s"] + walk_s) + 1.0)
    rec = _translated(rec, 0, p["start_s"], p["speed_m_s"], walk_s)
    joints = np.array(rec.joints, np.float32)
    joints[:, :, 0] -= 2.0
    distance = max(0.9, min(float(p["distance_m"]), participant_distance_m - 0.5))
    return PersonSpec(dataclasses.replace(rec, joints=joints), distance=distance, bearing=0.0,
                      facing=math.pi / 2, hand_prop="none")
