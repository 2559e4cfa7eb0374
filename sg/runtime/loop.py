"""The one per-frame loop of the greeter: camera -> perception -> mining -> robot -> policy -> robot.

    loop = GreeterLoop(camera, perception, policy, robot, clock=...)
    loop.reset(now)
    while running:
        step = loop.step()        # one frame; StopIteration when the camera has no more frames

``sg.hardware.deploy`` runs it on the G1 and every scenario of the harness runs it in simulation; only the
edges passed in differ. Nothing outside the sensors reaches it: no recording phases, labels,
participant ids or true positions. Scoring, recording and reports watch from outside, through
``LoopObserver.on_step`` or the returned ``LoopStep``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from sg.control import make_observation
from sg.core.interfaces import Camera, LoopObserver, Miner, Perception, Policy, Robot
from sg.core.types import Behavior, Command, Frame, RobotState


@dataclass(frozen=True)
class LoopStep:
    """What one pass of the loop saw and did."""

    t: float                        # the loop's clock at this frame, seconds
    frame: Frame | None             # None when the camera read timed out (a dropped frame)
    output: Any                     # the PerceptionOutput, None for a dropped frame
    command: Command | None         # the command executed this frame, None when nothing was sent
    robot: RobotState               # the robot's state after this frame's command and control tick
    controller_s: float             # seconds spent on robot observe + policy + execute + tick


class GreeterLoop:
    """Runs one frame at a time: read, perceive, mine, feed the robot, decide, execute, tick the robot.

    ``clock`` gives the time of a dropped frame (the frame's own time is used otherwise);
    ``tick_robot`` runs the robot's control step from the loop, as the simulation and video
    replays do (on the live G1 a control thread ticks it on the wall clock instead).
    """

    def __init__(self, camera: Camera, perception: Perception, policy: Policy, robot: Robot, *,
                 miner: Miner | None = None, observers: Sequence[LoopObserver] = (),
                 clock: Callable[[], float] = time.monotonic, tick_robot: bool = True):
        self.camera, self.perception, self.policy, self.robot = camera, perception, policy, robot
        self.miner = miner
        self.observers = list(observers)
        self.clock = clock
        self.tick_robot = tick_robot
        self.last_action_t = -math.inf
        self.frames = 0
        self.dropped = 0

    def reset(self, now: float = 0.0) -> None:
        """Start afresh (between trials): perception, policy and robot forget everything."""
        self.perception.reset()
        self.policy.reset()
        self.robot.reset(now)
        self.last_action_t = -math.inf
        self.frames = self.dropped = 0

    def step(self) -> LoopStep:
        """One pass; raises StopIteration when the camera has no more frames (end of a video)."""
        try:
            frame = self.camera.read()
        except TimeoutError:
            frame = None
        except EOFError:
            raise StopIteration from None
        output = command = None
        if frame is None:
            self.dropped += 1
            now = float(self.clock())
            c0 = time.perf_counter()
        else:
            self.frames += 1
            now = float(frame.t)
            output = self.perception.step(frame)
            if self.miner is not None:
                self.miner.add_frame(frame)
                for window, prediction in zip(output.windows, output.predictions):
                    self.miner.observe(window, prediction)
            c0 = time.perf_counter()
            self.robot.observe(now, output.people, bool(output.predictions))
            observation = make_observation(output, self.robot.state(), self.last_action_t)
            command = self.policy.decide(observation, now)
            if command is not None and command.behavior is not Behavior.NONE:
                self.robot.execute(command)
                self.last_action_t = now
            else:
                command = None
        if self.tick_robot:
            # The robot's control runs on the clock, never behind it: a late frame's old capture time
            # must not hold back its watchdog and safety checks (on the G1 its own thread ticks it).
            self.robot.tick(max(now, float(self.clock())))
        step = LoopStep(now, frame, output, command, self.robot.state(), time.perf_counter() - c0)
        for observer in self.observers:
            observer.on_step(step)
        return step
