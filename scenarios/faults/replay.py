"""Fast mode under faults: the trace replay with the plan's faults on what the stack saw.

The camera-level faults and odometry drift use the same wrappers as the MuJoCo world
(``FaultyCamera``, ``DriftingLink``); a frozen camera pins the replayed frame. The replay has no
detector, tracker or pose estimator to wrap, so their faults act on what perception handed the
controller: people missing or added, track ids switched, no fresh predictions while keypoints have
no confidence (the recorded windows would not exist), distances missing or off. A participant
who walks toward the robot comes nearer along the line of sight (true and perceived distance).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from scenarios.env.replay import TraceReplay, TraceCamera
from scenarios.faults.injectors import DriftingLink, FaultHub, FaultyCamera
from sg.control import PersonState
from sg.core.types import Frame, Track
from sg.perception.stack import PerceptionOutput


class _FrozenIndex:
    """The trace camera, pinned to one recorded frame while the camera is frozen."""

    def __init__(self, camera: TraceCamera, hub: FaultHub):
        self.camera, self.hub = camera, hub
        self._pinned: int | None = None

    def read(self) -> Frame:
        frame = self.camera.read()
        if self.hub.during("frozen_camera", frame.t):
            if self._pinned is None:
                self._pinned = frame.index
            return dataclasses.replace(frame, index=self._pinned)
        self._pinned = None
        return frame

    def close(self) -> None:
        self.camera.close()


class FaultyReplay(TraceReplay):
    """A ``TraceReplay`` whose trials run under ``hub.plan`` (set it with ``hub.begin`` before each trial)."""

    sensing = "replay+faults"

    def __init__(self, traces, hub: FaultHub):
        super().__init__(traces)
        self.hub = hub
        self.camera = FaultyCamera(_FrozenIndex(TraceCamera(self), hub), hub, clock=lambda: self.t)
        self.robot.link = DriftingLink(self.link, hub, clock=lambda: self.t)

    def step(self, frame: Frame) -> PerceptionOutput:
        """What the stack saw, with the plan's faults."""
        out = super().step(frame)
        hub, t = self.hub, float(frame.t)
        people = list(out.people)
        if hub.during("detector_misses", t) or hub.draw("detector_misses"):
            people = []
        switch = hub.on("track_switch")
        if switch is not None and t - hub.t0 >= float(switch["at_s"]):
            people = [dataclasses.replace(p, track_id=p.track_id + 1000,
                                          prediction=None if p.prediction is None else
                                          dataclasses.replace(p.prediction, track_id=p.track_id + 1000))
                      for p in people]
        predictions = tuple(p.prediction for p in people if p.prediction is not None) if out.predictions else ()
        if hub.during("zero_confidence", t):
            people = [dataclasses.replace(p, prediction=None, confident_label=None) for p in people]
            predictions = ()
        if hub.during("depth_dropout", t):
            people = [dataclasses.replace(p, distance=math.nan) for p in people]
        elif people and hub.draw("depth_spike"):
            offset = float(hub.on("depth_spike")["offset_m"])
            people = [dataclasses.replace(p, distance=max(0.1, p.distance + offset)) for p in people]
        if hub.draw("ghost_detections"):
            g = hub.on("ghost_detections")
            w, h = self.image_size
            x = float(g["x"]) * w
            people.append(PersonState(track_id=999, prediction=None, confident_label=None, face_present=False,
                                      distance=float(g["distance_m"]), xyxy=np.float32([x, 0.25 * h, x + 0.18 * w, 0.92 * h]),
                                      last_seen=t))
        tracks = tuple(Track(p.track_id, p.xyxy, 1.0) for p in people)
        target = out.target
        if target is not None and switch is not None and t - hub.t0 >= float(switch["at_s"]):
            target += 1000
        if not any(p.track_id == target for p in people):
            target = people[0].track_id if people and people[0].track_id != 999 else None
        return dataclasses.replace(out, tracks=tracks, people=tuple(people), predictions=predictions, target=target)

    def _seen_from_robot(self, i: int) -> tuple[float, float]:
        """(true distance, bearing): the recording's position, nearer by what the participant has walked."""
        true, bearing = super()._seen_from_robot(i)
        p = self.hub.on("person_approaches")
        if p is None:
            return true, bearing
        stroke_end = float(self.traces.trials["stroke"][self._index][1])
        start = max(0.0, stroke_end + float(p["after_stroke_s"]))
        walked = float(p["speed_m_s"]) * min(max(0.0, self.t - start), float(p["walk_s"]))
        return max(0.05, true - walked), bearing

    def begin(self, index: int, rng: np.random.Generator):
        """Start trial ``index``."""
        self._index = int(index)
        info = super().begin(index, rng)
        self.camera._late = None
        self.camera._frozen_frame = None
        self.camera.camera._pinned = None
        return info
