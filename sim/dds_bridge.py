"""DDS bridge: the simulated G1 speaks the real robot's DDS topics and RPC services.

Like unitree_mujoco, the world publishes ``rt/lowstate`` (unitree_hg LowState_: 29 motor
q/dq/tau, pelvis IMU) and ``rt/sportmodestate`` (base position, velocity, yaw) and accepts
``rt/lowcmd`` and ``rt/arm_sdk`` on DDS domain 1 over loopback. Beyond unitree_mujoco, it
also serves the high-level ``sport`` (LocoClient: SetVelocity, SetTaskId) and ``arm``
(G1ArmActionClient: ExecuteAction) RPC services, so ``sg.hardware.g1.G1Robot`` (the code that
drives the real robot) drives the simulated one through real DDS.

``SimLocomotion`` stands in for the G1's on-board locomotion and arm services: velocity
commands hold for their lease and are followed with acceleration limits; it does **not**
keep people at a distance, so the social distance measured in a DDS run is what the robot
backend itself achieved. Low-level ``rt/lowcmd`` sets the position targets of our position-
servo model (kp/kd/tau are ignored: the world's actuators are position servos, not torque
motors), and ``rt/arm_sdk`` blends upper-body targets with weight ``motor_cmd[29].q``; both
hold their last message, as on the robot. CRC fields are not checked.

``DdsG1Robot`` sits in ``world.robot``: ``execute``/``state`` go to a G1Robot whose link is
DDS, and ``world.step`` drives the bridge (publish, then the robot's control tick). Use
``attach_dds_robot(world, stack)`` in a closed loop, or ``python -m sim.dds_bridge`` to serve
a world to another process (e.g. an SDK example pointed at domain 1, interface lo).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from sg.hardware.g1 import G1Robot, G1RobotConfig
from sg.hardware.g1_link import (
    API_EXECUTE_ACTION,
    API_SET_TASK,
    API_SET_VELOCITY,
    ARM_ACTION_RELEASE,
    ARM_API_VERSION,
    ARM_SDK_TOPIC,
    ARM_SDK_WEIGHT_INDEX,
    ARM_SERVICE,
    LOWSTATE_TOPIC,
    SPORT_API_VERSION,
    SPORT_SERVICE,
    SPORTSTATE_TOPIC,
    TASK_SHAKE_REACH,
    TASK_SHAKE_WITHDRAW,
    TASK_WAVE,
    UPPER_BODY,
    UnitreeSdkLink,
    init_dds,
)
from sg.types import Behavior, Command, RobotState
from sim.g1 import ARM_MOTIONS, JOINT_NAMES, PELVIS, STAND_CTRL, gait_targets

LOWCMD_TOPIC = "rt/lowcmd"
RPC_NOT_IMPLEMENTED = 3203
ARM_ACTIONS = {26: Behavior.WAVE_BACK, 27: Behavior.HANDSHAKE}  # "high wave", "shake hand"
_SHAKE_REACH_S = 1.0  # the handshake motion's reach-out phase (sim.g1 ARM_MOTIONS keyframe)


@dataclass(frozen=True)
class DdsBridgeConfig:
    """Where the bridge talks and how the stand-in locomotion moves."""

    domain_id: int = 1               # unitree_mujoco's simulation domain (the robot uses 0)
    interface: str = "lo"
    max_speed: float = 0.8           # m/s: what the G1's own controller would follow at most
    max_accel: float = 1.0           # m/s^2
    max_turn_rate: float = 1.5       # rad/s
    gait_speed: float = 0.5          # leg-swing amplitude 1 at this speed (animation only)


class SimLocomotion:
    """The G1's built-in locomotion and arm services, simulated: velocity leases, arm tasks, arm_sdk blending."""

    def __init__(self, config: DdsBridgeConfig = DdsBridgeConfig()):
        self.config = config
        self._lock = threading.Lock()
        self.reset(0.0)

    def reset(self, t: float) -> None:
        """Stand at the origin facing +x."""
        with self._lock:
            self.t = t
            self.xy = np.zeros(2)
            self.yaw = 0.0
            self.vx = self.vy = self.vyaw = 0.0
            self._cmd = (0.0, 0.0, 0.0)
            self._lease_until = -math.inf
            self._motion: tuple[Behavior, float, float | None] | None = None  # (motion, start, hold at)
            self._arm_q = np.zeros(len(UPPER_BODY))
            self._arm_w = 0.0
            self._low_q: np.ndarray | None = None
            self._gait = 0.0
            self.requests: list[tuple[float, str, tuple]] = []  # RPC requests that arrived over DDS
            self.arm_sdk_messages = 0

    # --- service handlers (DDS threads) ------------------------------------------------------
    def set_velocity(self, vx: float, vy: float, vyaw: float, duration: float) -> None:
        """SetVelocity: follow (vx, vy, vyaw) for ``duration`` s, then stop."""
        with self._lock:
            self.requests.append((self.t, "set_velocity", (vx, vy, vyaw, duration)))
            self._cmd = (float(vx), float(vy), float(vyaw))
            self._lease_until = self.t + max(0.0, float(duration))

    def set_task(self, task_id: int) -> int:
        """SetTaskId: 0/1 wave hand, 2 shake hand (reach out and hold), 3 withdraw."""
        with self._lock:
            self.requests.append((self.t, "set_task", (task_id,)))
            if task_id in (TASK_WAVE, 1):
                self._motion = (Behavior.WAVE_BACK, self.t, None)
            elif task_id == TASK_SHAKE_REACH:
                self._motion = (Behavior.HANDSHAKE, self.t, self.t + _SHAKE_REACH_S)
            elif task_id == TASK_SHAKE_WITHDRAW:
                # resume where the reach-out holds, then play the rest (shake, withdraw)
                self._motion = (Behavior.HANDSHAKE, self.t - _SHAKE_REACH_S, None)
            else:
                return RPC_NOT_IMPLEMENTED
            return 0

    def arm_action(self, action_id: int) -> int:
        """ExecuteAction: 99 releases the arm, 26 high wave, 27 shake hand; others are not simulated."""
        with self._lock:
            self.requests.append((self.t, "arm_action", (action_id,)))
            if action_id == ARM_ACTION_RELEASE:
                self._motion = None
                return 0
            if action_id in ARM_ACTIONS:
                self._motion = (ARM_ACTIONS[action_id], self.t, None)
                return 0
            return RPC_NOT_IMPLEMENTED

    def arm_sdk(self, q: np.ndarray, weight: float) -> None:
        """rt/arm_sdk: upper-body targets blended in with ``weight``."""
        with self._lock:
            self.arm_sdk_messages += 1
            self._arm_q = np.asarray(q, np.float64).copy()
            self._arm_w = float(np.clip(weight, 0.0, 1.0))

    def lowcmd(self, q: np.ndarray) -> None:
        """rt/lowcmd: position targets for all 29 joints."""
        with self._lock:
            self._low_q = np.asarray(q, np.float64).copy()

    # --- stepping (world thread) ------------------------------------------------------------------
    def update(self, t: float, dt: float) -> np.ndarray:
        """Advance the base by ``dt`` to ``t``; return the (29,) joint position targets."""
        cfg = self.config
        with self._lock:
            self.t = t
            vx, vy, vyaw = self._cmd if t < self._lease_until else (0.0, 0.0, 0.0)
            vx = float(np.clip(vx, -cfg.max_speed, cfg.max_speed))
            vy = float(np.clip(vy, -cfg.max_speed, cfg.max_speed))
            step = cfg.max_accel * dt
            self.vx += float(np.clip(vx - self.vx, -step, step))
            self.vy += float(np.clip(vy - self.vy, -step, step))
            self.vyaw = float(np.clip(vyaw, -cfg.max_turn_rate, cfg.max_turn_rate))
            c, s = math.cos(self.yaw), math.sin(self.yaw)
            self.xy = self.xy + dt * np.array([c * self.vx - s * self.vy, s * self.vx + c * self.vy])
            self.yaw = float(math.remainder(self.yaw + self.vyaw * dt, math.tau))
            return self._joint_targets(t, dt)

    def _joint_targets(self, t: float, dt: float) -> np.ndarray:
        speed = math.hypot(self.vx, self.vy)
        if speed > 1e-6:
            self._gait += 2 * math.pi * 1.6 * dt
            q = gait_targets(self._gait, min(1.0, speed / self.config.gait_speed))
        else:
            q = STAND_CTRL.copy()
        if self._motion is not None:
            behavior, start, hold_at = self._motion
            motion = ARM_MOTIONS[behavior]
            elapsed = (min(t, hold_at) if hold_at is not None else t) - start
            if elapsed >= motion.duration:
                self._motion = None
            else:
                upper = list(UPPER_BODY)
                q[upper] = motion.targets(elapsed)[upper]
        # like the robot, the last rt/arm_sdk and rt/lowcmd commands hold until the next one (or a reset):
        # a sender releases the arms by fading the weight to 0, not by going silent
        if self._arm_w > 0:
            upper = list(UPPER_BODY)
            q[upper] = (1 - self._arm_w) * q[upper] + self._arm_w * self._arm_q
        if self._low_q is not None:
            q = self._low_q.copy()
        return q

    @property
    def speed(self) -> float:
        """Horizontal base speed, m/s."""
        return math.hypot(self.vx, self.vy)


_rpc_lock = threading.Lock()
_rpc_servers: list = []
_active_bridge: "DdsBridge | None" = None


def _serve_rpc(server_cls, bridge: "DdsBridge") -> None:
    """Start the sport and arm RPC servers once per process; requests go to the newest open bridge.

    The SDK's servers cannot be stopped, so a second bridge in one process (tests, trials)
    takes over the running servers instead of starting competing ones.
    """
    global _active_bridge

    def route(name):
        def handler(parameter: str):
            with _rpc_lock:
                target = _active_bridge
            if target is None:
                return RPC_NOT_IMPLEMENTED, ""
            return getattr(target, name)(parameter)
        return handler

    class _Sport(server_cls):
        def Init(self):
            self._SetApiVersion(SPORT_API_VERSION)
            self._RegistHandler(API_SET_VELOCITY, route("_on_set_velocity"), False)
            self._RegistHandler(API_SET_TASK, route("_on_set_task"), False)

    class _Arm(server_cls):
        def Init(self):
            self._SetApiVersion(ARM_API_VERSION)
            self._RegistHandler(API_EXECUTE_ACTION, route("_on_execute_action"), False)

    with _rpc_lock:
        _active_bridge = bridge
        if _rpc_servers:
            return
        for server in (_Sport(SPORT_SERVICE), _Arm(ARM_SERVICE)):
            server.Init()
            server.Start(False)
            _rpc_servers.append(server)


class DdsBridge:
    """Serves ``sport``/``arm`` RPC, subscribes rt/lowcmd and rt/arm_sdk, publishes rt/lowstate and rt/sportmodestate."""

    def __init__(self, world, loco: SimLocomotion, config: DdsBridgeConfig = DdsBridgeConfig()):
        init_dds(config.domain_id, config.interface)
        from unitree_sdk2py.core.channel import ChannelPublisher, ChannelSubscriber
        from unitree_sdk2py.idl.default import unitree_go_msg_dds__SportModeState_, unitree_hg_msg_dds__LowState_
        from unitree_sdk2py.idl.unitree_go.msg.dds_ import SportModeState_
        from unitree_sdk2py.idl.unitree_hg.msg.dds_ import LowCmd_, LowState_
        from unitree_sdk2py.rpc.server import Server

        self.world, self.loco, self.config = world, loco, config
        self._new_lowstate, self._new_sportstate = unitree_hg_msg_dds__LowState_, unitree_go_msg_dds__SportModeState_
        m = world.model
        self._qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in JOINT_NAMES])
        self._dadr = np.array([m.jnt_dofadr[m.joint(n).id] for n in JOINT_NAMES])
        self._pelvis = m.body(PELVIS).id
        self._tick = 0

        _serve_rpc(Server, self)
        self._lowstate_pub = ChannelPublisher(LOWSTATE_TOPIC, LowState_)
        self._lowstate_pub.Init()
        self._sport_pub = ChannelPublisher(SPORTSTATE_TOPIC, SportModeState_)
        self._sport_pub.Init()
        self._subs = [ChannelSubscriber(LOWCMD_TOPIC, LowCmd_), ChannelSubscriber(ARM_SDK_TOPIC, LowCmd_)]
        self._subs[0].Init(self._on_lowcmd, 10)
        self._subs[1].Init(self._on_arm_sdk, 10)

    # --- RPC handlers: (code, data) -----------------------------------------------------------
    def _on_set_velocity(self, parameter: str):
        p = json.loads(parameter)
        vx, vy, vyaw = (float(v) for v in p["velocity"])
        self.loco.set_velocity(vx, vy, vyaw, float(p.get("duration", 1.0)))
        return 0, ""

    def _on_set_task(self, parameter: str):
        return self.loco.set_task(int(json.loads(parameter)["data"])), ""

    def _on_execute_action(self, parameter: str):
        return self.loco.arm_action(int(json.loads(parameter)["data"])), ""

    def _on_lowcmd(self, msg) -> None:
        self.loco.lowcmd(np.array([msg.motor_cmd[i].q for i in range(len(JOINT_NAMES))]))

    def _on_arm_sdk(self, msg) -> None:
        self.loco.arm_sdk(np.array([msg.motor_cmd[i].q for i in UPPER_BODY]), float(msg.motor_cmd[ARM_SDK_WEIGHT_INDEX].q))

    # --- state out ---------------------------------------------------------------------------
    def publish(self) -> None:
        """Publish the world's current robot state on rt/lowstate and rt/sportmodestate."""
        d = self.world.data
        low = self._new_lowstate()
        self._tick += 1
        low.tick = self._tick
        q, dq = d.qpos[self._qadr], d.qvel[self._dadr]
        tau = d.qfrc_actuator[self._dadr]
        for i in range(len(JOINT_NAMES)):
            ms = low.motor_state[i]
            ms.mode, ms.q, ms.dq, ms.tau_est = 1, float(q[i]), float(dq[i]), float(tau[i])
        quat = d.xquat[self._pelvis]
        low.imu_state.quaternion = [float(v) for v in quat]
        w, x, y, z = (float(v) for v in quat)
        low.imu_state.rpy = [math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
                             math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))),
                             math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))]
        self._lowstate_pub.Write(low)
        sport = self._new_sportstate()
        loco = self.loco
        sport.position = [float(loco.xy[0]), float(loco.xy[1]), float(d.xpos[self._pelvis][2])]
        c, s = math.cos(loco.yaw), math.sin(loco.yaw)
        sport.velocity = [c * loco.vx - s * loco.vy, s * loco.vx + c * loco.vy, 0.0]
        sport.yaw_speed = float(loco.vyaw)
        sport.imu_state.rpy = [0.0, 0.0, float(loco.yaw)]
        self._sport_pub.Write(sport)

    def close(self) -> None:
        """Stop answering RPC, subscribing and publishing."""
        global _active_bridge
        with _rpc_lock:
            if _active_bridge is self:
                _active_bridge = None
        for sub in self._subs:
            sub.Close()
        self._lowstate_pub.Close()
        self._sport_pub.Close()


def camera_geometry(world) -> dict:
    """G1RobotConfig fields (image width, horizontal field of view) of the world's head camera."""
    intr = world.camera.intrinsics
    return {"image_width": int(intr.width), "hfov_rad": math.radians(intr.hfov_deg)}


class _LocoPose:
    """The base pose World reads for distances: the stand-in locomotion's ground truth."""

    loco: SimLocomotion

    @property
    def xy(self) -> np.ndarray:
        """Ground-truth base position."""
        return self.loco.xy

    @property
    def yaw(self) -> float:
        """Ground-truth base heading."""
        return self.loco.yaw


class DdsG1Robot(_LocoPose):
    """world.robot for DDS runs: sg Robot calls go to a G1Robot over DDS; the world steps the stand-in locomotion."""

    def __init__(self, world, config: DdsBridgeConfig = DdsBridgeConfig(), robot_config: G1RobotConfig | None = None,
                 connect_timeout_s: float = 5.0):
        self.world = world
        self.loco = SimLocomotion(config)
        self.bridge = DdsBridge(world, self.loco, config)
        robot_config = robot_config or G1RobotConfig(**camera_geometry(world))
        # loopback answers in milliseconds; a short timeout keeps discovery retries quick
        self.client = G1Robot(UnitreeSdkLink(config.domain_id, config.interface, rpc_timeout_s=0.2), robot_config,
                              clock=lambda: float(world.t))
        self._wait_for_services(connect_timeout_s)

    def _wait_for_services(self, timeout_s: float) -> None:
        """DDS discovery takes a moment: call StopMove until the sport service answers."""
        deadline = time.monotonic() + timeout_s
        while self.client.link.stop_move() != 0:
            if time.monotonic() > deadline:
                raise RuntimeError(f"the simulated G1's sport service did not answer over DDS within {timeout_s} s")
            time.sleep(0.05)
        self.loco.reset(float(self.world.t))

    # --- sg Robot ---------------------------------------------------------------------------------
    def execute(self, command: Command) -> None:
        """Send the command through the real robot backend."""
        self.client.execute(command)

    def state(self) -> RobotState:
        """The robot backend's view of the robot (odometry from rt/sportmodestate)."""
        return self.client.state()

    def observe(self, now: float, people: Sequence, fresh_prediction: bool) -> None:
        """Perception feed for the backend's safety checks and watchdog."""
        self.client.observe(now, people, fresh_prediction)

    # --- what World expects of its robot ----------------------------------------------------------
    def reset(self, t: float) -> None:
        """Between trials: the backend stops and forgets; the locomotion stands at the origin."""
        self.client.reset(t)
        self.loco.reset(t)

    def update(self, t: float, dt: float) -> np.ndarray:
        """One world step: publish state, run the backend's control tick (RPC over DDS), move the base."""
        self.bridge.publish()
        self.client.tick(t)
        return self.loco.update(t, dt)

    def close(self) -> None:
        """StopMove and release the DDS endpoints."""
        self.client.close()
        self.bridge.close()


class ObservingStack:
    """A perception stack that also feeds each output to the DDS robot backend (its watchdog heartbeat)."""

    def __init__(self, stack, robot: DdsG1Robot):
        self._stack, self._robot = stack, robot

    def step(self, frame):
        """The wrapped stack's step, then ``robot.observe``."""
        out = self._stack.step(frame)
        self._robot.observe(out.t, out.people, bool(out.predictions))
        return out

    def reset(self) -> None:
        """Reset the wrapped stack."""
        self._stack.reset()

    def __getattr__(self, name):
        return getattr(self._stack, name)


def attach_dds_robot(world, stack, config: DdsBridgeConfig = DdsBridgeConfig()) -> tuple[DdsG1Robot, ObservingStack]:
    """Put a DDS-driven G1 into ``world.robot`` and wrap ``stack`` to feed it; returns (robot, stack)."""
    robot = DdsG1Robot(world, config)
    world.robot = robot
    robot.reset(float(world.t))
    return robot, ObservingStack(stack, robot)


def build_parser() -> argparse.ArgumentParser:
    """CLI of the standalone bridge."""
    p = argparse.ArgumentParser(
        prog="python -m sim.dds_bridge",
        description="Serve the simulated G1 over DDS like the real robot: rt/lowstate and rt/sportmodestate out, "
                    "rt/lowcmd and rt/arm_sdk in, and the sport (LocoClient) and arm (G1ArmActionClient) RPC "
                    "services, so SDK programs initialised with ChannelFactoryInitialize(DOMAIN, INTERFACE) drive it.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--domain", type=int, default=1, help="DDS domain id (the real robot uses 0; keep the sim apart)")
    p.add_argument("--interface", default="lo", help="network interface for DDS (loopback keeps it on this machine)")
    p.add_argument("--seconds", type=float, default=60.0, help="how long to run, in simulated seconds")
    p.add_argument("--realtime", action="store_true", help="pace the simulation to the wall clock")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run an empty greeter world and serve it over DDS."""
    from sim.world import World, WorldConfig

    args = build_parser().parse_args(argv)
    config = DdsBridgeConfig(domain_id=args.domain, interface=args.interface)
    with World(WorldConfig(sensing="ground-truth")) as world:
        loco = SimLocomotion(config)
        try:
            bridge = DdsBridge(world, loco, config)
        except ImportError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        world.robot = _ServedRobot(world, loco, bridge)
        world.reset([])
        start = time.monotonic()
        print(f"serving the simulated G1 on DDS domain {args.domain}, interface {args.interface} (Ctrl-C stops)")
        try:
            while world.t < args.seconds:
                world.step()
                if args.realtime:
                    time.sleep(max(0.0, world.t - (time.monotonic() - start)))
        except KeyboardInterrupt:
            pass
    return 0


class _ServedRobot(_LocoPose):
    """world.robot when another process is the robot backend: only the locomotion and the bridge run here."""

    def __init__(self, world, loco: SimLocomotion, bridge: DdsBridge):
        self.loco, self.bridge = loco, bridge

    def reset(self, t: float) -> None:
        self.loco.reset(t)

    def update(self, t: float, dt: float) -> np.ndarray:
        self.bridge.publish()
        return self.loco.update(t, dt)


if __name__ == "__main__":
    sys.exit(main())
