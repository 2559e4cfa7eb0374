"""The World (contract C): one MjModel/MjData, the sim clock, the G1, avatars, props and sensors.

    world = World(WorldConfig(variant="indoor"), seed=0)
    world.reset([PersonSpec(recording, distance=2.0, bearing=0.0)])
    for _ in range(90):
        world.step()
        frame = world.camera.read()
        poses = world.pose_estimator.estimate(frame, tracks)

``step()`` advances exactly one camera frame (1/fps): avatar replay, the robot's body, physics.

The robot is the real G1's code: ``world.robot`` is ``sg.hardware.g1.G1Robot`` over
``world.link`` (``sim.robot.SimLink``, the G1's own locomotion and arm services). It steers on
what it is told it perceives (``robot.observe``) and on its odometry; the world only integrates
the link each step. The per-frame order of a closed loop (``sg.runtime.loop.GreeterLoop``) is
``camera.read()`` -> perception -> ``robot.observe`` -> policy -> ``robot.execute`` ->
``robot.tick(world.t)`` -> ``world.step()``.

Ground truth (``keypoints_3d``, ``person_distance``, ``min_person_distance``, ``person_for_box``,
``contacts``) is for the sensors, which make their measurements from it, and for the scorer; none
of it is ever passed to the robot.
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from dataclasses import dataclass, field, replace  # noqa: E402
from typing import Sequence  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from sg.hardware.g1 import G1Robot, G1RobotConfig  # noqa: E402
from sg.hardware.g1_motions import JOINT_NAMES, STAND_CTRL  # noqa: E402
from sim.avatar import AvatarShape  # noqa: E402
from sim.camera import HeadCamera  # noqa: E402
from sim.g1 import CAMERAS, PELVIS, STAND_PELVIS_Z  # noqa: E402
from sim.lidar import LidarConfig, SimLidar  # noqa: E402
from sim.robot import SimLink, SimLinkConfig, robot_config  # noqa: E402
from sim.scene import SUPPORT_BODY, VARIANTS, PropSpec, build_scene  # noqa: E402
from sim.sensors import (NOISE_MODELS, SENSING_MODES, DetectorConfig, PersonObservation,  # noqa: E402
                         PoseNoiseConfig, ProjectedPoseSensor, SegmentationDetector, load_fit, match_boxes,
                         observe_person, reference_boxes)

_MAX_SUBSTEP_S = 0.002


class WorldError(ValueError):
    """A world configuration or person specification is invalid."""


class WorldPhysicsError(RuntimeError):
    """MuJoCo reported a simulation warning (instability) during a step."""


@dataclass(frozen=True)
class WorldConfig:
    """How the world is built; defaults: indoor, greeter camera mount, 640x480 at 30 FPS, rendered sensing."""

    variant: str = "indoor"
    props: tuple[PropSpec, ...] = ()
    camera: str = "greeter"              # "greeter" (2 deg up) or "factory" (47.6 deg down)
    width: int = 640
    height: int = 480
    fps: float = 30.0
    sensing: str = "rendered"            # or "ground-truth": exact keypoints, full confidence; or "pixels":
                                         # MediaPipe Holistic on the rendered RGB (sim.pixel_sensor)
    avatar: str = "capsule"              # or "mesh": skinned MakeHuman people on the same bodies (sim.humans)
    depth: bool = False                  # also render a depth image in Frame.depth (costs ~15-30 ms)
    robot_dynamics: bool = True          # False: the robot is posed kinematically (datasets, no contacts)
    max_people: int = 3                  # avatar slots compiled up front (more are added on demand)
    seg_downscale: int = 4               # segmentation for boxes renders at width/4 x height/4
    light_scale: float = 1.0             # every light's intensity times this (below 1: a dimmer room)
    light_jitter: float = 0.0            # +- fraction of light intensity drawn at each reset
    walk_speed: float = 1.0              # m/s for PersonSpec.walk_in
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    noise: PoseNoiseConfig = field(default_factory=PoseNoiseConfig)
    noise_model: str = "fitted"          # the rendered sensor draws detections, errors and confidences from the fit to
                                         # the pixel sensor (noise.fit, else assets/sensors/fitted_mediapipe.json; sim.calibrate),
                                         # or "modelled": PoseNoiseConfig's hand-set figures
    link: SimLinkConfig = field(default_factory=SimLinkConfig)
    lidar: LidarConfig | None = field(default_factory=LidarConfig)  # None: a G1 without its head lidar (camera only)
    robot: G1RobotConfig = field(default_factory=G1RobotConfig)  # its camera geometry is the head camera's

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise WorldError(f"WorldConfig.variant: {self.variant!r} is not one of {', '.join(VARIANTS)}")
        if self.camera not in CAMERAS:
            raise WorldError(f"WorldConfig.camera: {self.camera!r} is not one of {', '.join(CAMERAS)}")
        if self.sensing not in SENSING_MODES:
            raise WorldError(f"WorldConfig.sensing: {self.sensing!r} is not one of {', '.join(SENSING_MODES)}")
        if not (16 <= self.width <= 4096 and 16 <= self.height <= 4096):
            raise WorldError(f"WorldConfig.width/height: {self.width}x{self.height} outside 16..4096")
        if not (1.0 <= self.fps <= 240.0):
            raise WorldError(f"WorldConfig.fps: {self.fps} outside 1..240")
        if not (math.isfinite(self.light_scale) and 0.05 <= self.light_scale <= 3.0):
            raise WorldError(f"WorldConfig.light_scale: {self.light_scale} outside 0.05..3")
        if self.max_people < 1:
            raise WorldError(f"WorldConfig.max_people: must be >= 1, got {self.max_people}")
        if self.noise_model not in NOISE_MODELS:
            raise WorldError(f"WorldConfig.noise_model: {self.noise_model!r} is not one of {', '.join(NOISE_MODELS)}")


@dataclass(frozen=True)
class PersonSpec:
    """One person: a recording replayed at (distance, bearing) from the robot, facing it when facing=0."""

    recording: object                     # sim.motion.recording.Recording
    distance: float
    bearing: float
    facing: float = 0.0
    start_delay_s: float = 0.0
    walk_in: bool = False
    hand_prop: str = "auto"               # "auto" (what the recording's meta["prop"] declares), "phone" or "none"

    def validate(self, k: int) -> None:
        """Raise WorldError naming the field of people[k] that is wrong."""
        joints = getattr(self.recording, "joints", None)
        if not isinstance(joints, np.ndarray) or joints.ndim != 3 or joints.shape[1:] != (133, 3):
            raise WorldError(f"people[{k}].recording.joints: need a (T,133,3) array, got "
                             f"{getattr(joints, 'shape', type(joints).__name__)}")
        if not (np.isfinite(self.distance) and 0.3 <= self.distance <= 30.0):
            raise WorldError(f"people[{k}].distance: {self.distance} m outside 0.3..30")
        if not (np.isfinite(self.bearing) and np.isfinite(self.facing)):
            raise WorldError(f"people[{k}].bearing/facing: must be finite")
        if self.start_delay_s < 0:
            raise WorldError(f"people[{k}].start_delay_s: must be >= 0, got {self.start_delay_s}")
        if self.hand_prop not in ("auto", "phone", "none"):
            raise WorldError(f"people[{k}].hand_prop: {self.hand_prop!r} is not auto, phone or none")


_STEP_HZ = 0.9  # leg-swing cycles per second while walking in (two steps per cycle)
_LEGS = ((11, (13, 15, 17, 18, 19)), (12, (14, 16, 20, 21, 22)))


def _swing_legs(local: np.ndarray, angle: float) -> np.ndarray:
    """Swing the legs of (133,3) participant-frame keypoints about the hips (a walking animation)."""
    out = local.copy()
    for sign, (hip, chain) in zip((1.0, -1.0), _LEGS):
        a = sign * angle
        rel = out[list(chain)] - out[hip]
        out[list(chain)] = out[hip] + Rotation.from_euler("y", a).apply(rel)
    return out


class _Replay:
    """Places a recording in the world: position, heading, optional walk-in, and time lookup."""

    def __init__(self, spec: PersonSpec, walk_speed: float):
        rec = spec.recording
        self.joints = np.asarray(rec.joints, np.float64)
        self.fps = float(rec.fps)
        self.delay = spec.start_delay_s
        self.goal = spec.distance * np.array([np.cos(spec.bearing), np.sin(spec.bearing)])
        self.yaw = spec.bearing + np.pi + spec.facing
        self.walk_s = self.turn_s = 0.0
        if spec.walk_in:
            away = spec.bearing + 0.5
            self.start = self.goal + 2.5 * np.array([np.cos(away), np.sin(away)])
            self.walk_s = float(np.linalg.norm(self.goal - self.start)) / walk_speed
            self.walk_yaw = float(np.arctan2(*(self.goal - self.start)[::-1]))
            self.turn_s = 1.0

    def keypoints(self, t: float) -> np.ndarray:
        """(133,3) world keypoints at world time t."""
        tau = t - self.delay
        pos, yaw = self.goal, self.yaw
        swing = 0.0
        if tau < self.walk_s:
            s = max(tau, 0.0) / self.walk_s
            pos, yaw = self.start + s * (self.goal - self.start), self.walk_yaw
            swing = 0.35 * np.sin(2 * np.pi * _STEP_HZ * max(tau, 0.0)) if tau > 0 else 0.0
        elif tau < self.walk_s + self.turn_s:
            s = (tau - self.walk_s) / self.turn_s
            yaw = self.walk_yaw + s * float(np.angle(np.exp(1j * (self.yaw - self.walk_yaw))))
        rec_t = max(0.0, tau - self.walk_s - self.turn_s) if self.walk_s else max(0.0, tau)
        x = rec_t * self.fps
        i0 = int(min(np.floor(x), len(self.joints) - 1))
        i1 = min(i0 + 1, len(self.joints) - 1)
        a = x - i0 if i1 > i0 else 0.0
        local = (1 - a) * self.joints[i0] + a * self.joints[i1]
        if swing:
            local = _swing_legs(local, swing)
        return Rotation.from_euler("z", yaw).apply(local) + np.array([pos[0], pos[1], 0.0])


def _phone_hand(hand_prop: str, meta: dict) -> int | None:
    """Hand holding a phone (0 left, 1 right, None: none): the spec's override, else the recording's declaration."""
    prop = meta.get("prop", "none") if hand_prop == "auto" else hand_prop
    if prop != "phone":
        return None
    return 0 if meta.get("side", meta.get("handedness", "right")) == "left" else 1


class World:
    """The G1 greeter world: owns MjModel/MjData and the sim clock."""

    def __init__(self, config: WorldConfig = WorldConfig(), seed: int = 0):
        self.config = config
        self.dt = 1.0 / config.fps
        self.n_substeps = int(np.ceil(self.dt / _MAX_SUBSTEP_S - 1e-9))
        self.people: list[PersonSpec] = []
        self._replays: list[_Replay] = []
        self._seed = seed
        self.camera: HeadCamera | None = None
        seeds = np.random.SeedSequence(seed).spawn(4)
        self._build(config.max_people)
        self.camera = HeadCamera(self, CAMERAS[config.camera], config.width, config.height, config.depth,
                                 config.seg_downscale)
        if config.sensing == "pixels":   # one sensor, detector and pose estimator both (sim.pixel_sensor)
            from sim.pixel_sensor import PixelSensor
            self.detector = self.pose_estimator = PixelSensor(self, detector=config.detector,
                                                              seed=int(seeds[0].generate_state(1)[0]))
        else:
            self.detector = SegmentationDetector(self, config.detector, config.sensing, seed=int(seeds[0].generate_state(1)[0]))
            if config.noise_model == "modelled":
                noise = replace(config.noise, fit=None)
            else:
                noise = config.noise if config.noise.fit is not None else replace(config.noise, fit=load_fit())
            self.pose_estimator = ProjectedPoseSensor(self, noise, config.sensing,
                                                      seed=int(seeds[1].generate_state(1)[0]))
        self._rng = np.random.default_rng(seeds[2])
        self.lidar = None if config.lidar is None else SimLidar(self, config.lidar, seed=int(seeds[3].generate_state(1)[0]))
        self.link = SimLink(config.link, lidar=self.lidar)
        # The G1 backend's limits, with the bearing geometry of this world's head camera; with a lidar,
        # the robot approaches only while its scans arrive, as on the real G1.
        self.robot_config = replace(robot_config(self.camera.intrinsics, config.robot),
                                    require_lidar=config.lidar is not None)
        self.robot = G1Robot(self.link, self.robot_config, clock=lambda: self.t)
        self.reset([])

    # --- model -----------------------------------------------------------------------------------
    def _build(self, n_slots: int) -> None:
        spec, self.avatars = build_scene(self.config.variant, n_slots, self.config.props,
                                         width=self.config.width, height=self.config.height,
                                         avatar=self.config.avatar)
        m = spec.compile()
        m.opt.timestep = self.dt / self.n_substeps
        self.model, self.data = m, mujoco.MjData(m)
        for av in self.avatars:
            av.bind(m)
        self._qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in JOINT_NAMES])
        self._pelvis = m.body(PELVIS).id
        self._support = int(m.body_mocapid[m.body(SUPPORT_BODY).id])
        self._props = [int(m.body_mocapid[m.body(f"prop{k}").id]) for k in range(len(self.config.props))]
        self.robot_geom = (m.body_rootid == self._pelvis)[m.geom_bodyid]
        self.geom_owner = np.full(m.ngeom, -1, dtype=np.int64)
        for slot, av in enumerate(self.avatars):
            self.geom_owner[av.geom_ids] = slot
        self._light_diffuse = m.light_diffuse.copy()
        if self.camera is not None:
            self.camera.bind(m)

    # --- episode ---------------------------------------------------------------------------------
    def reset(self, people: Sequence[PersonSpec], seed: int | None = None) -> None:
        """Start an episode: robot at the origin facing +x, the given people placed, t = 0."""
        people = list(people)
        for k, p in enumerate(people):
            p.validate(k)
        if len(people) > len(self.avatars):
            self._build(len(people))
        if seed is not None:
            seeds = np.random.SeedSequence(seed).spawn(4)
            self.detector.rng = np.random.default_rng(seeds[0])
            self.pose_estimator.reset(int(seeds[1].generate_state(1)[0]))
            self._rng = np.random.default_rng(seeds[2])
            if self.lidar is not None:
                self.lidar.reset(int(seeds[3].generate_state(1)[0]))
        else:
            self.pose_estimator.reset()
            if self.lidar is not None:
                self.lidar.reset()
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        j = self.config.light_jitter
        m.light_diffuse[:] = self._light_diffuse * self.config.light_scale * (self._rng.uniform(1 - j, 1 + j) if j > 0 else 1.0)
        self.people = people
        self._replays = [_Replay(p, self.config.walk_speed) for p in people]
        for slot, av in enumerate(self.avatars):
            if slot < len(people):
                rec = people[slot].recording
                meta = getattr(rec, "meta", {}) or {}
                av.apply_shape(m, AvatarShape.from_recording(np.asarray(rec.joints, np.float64), meta),
                               _phone_hand(people[slot].hand_prop, meta))
            else:
                av.park(d)
        self.t = 0.0
        self.step_count = 0
        self._contacts = 0
        self._touching: set[tuple[int, int]] = set()
        self._kp_cache: dict[int, np.ndarray] = {}
        self._obs_cache: dict[int, PersonObservation] = {}
        self._boxes: dict[int, tuple[np.ndarray, int]] | None = None
        self.robot.reset(0.0)
        self.link.reset(0.0)
        d.qpos[:3] = (0.0, 0.0, STAND_PELVIS_Z)
        d.qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
        d.qpos[self._qadr] = STAND_CTRL
        d.ctrl[:] = STAND_CTRL
        d.mocap_pos[self._support] = (0.0, 0.0, STAND_PELVIS_Z)
        d.mocap_quat[self._support] = (1.0, 0.0, 0.0, 0.0)
        self._pose_avatars()
        mujoco.mj_forward(m, d)
        if self.camera is not None:
            self.camera.reset_index()
        if self.lidar is not None:
            self.lidar.prime(0.0)

    def step(self) -> None:
        """Advance one camera frame: avatars, the robot's body (its link's motion), physics (or kinematics)."""
        m, d = self.model, self.data
        self.t = (self.step_count + 1) * self.dt
        self.step_count += 1
        self._kp_cache.clear()
        self._obs_cache.clear()
        self._boxes = None
        ctrl = self.link.step(self.t)
        x, y = self.link.xy
        yaw_q = (np.cos(self.link.yaw / 2), 0.0, 0.0, np.sin(self.link.yaw / 2))
        d.mocap_pos[self._support] = (x, y, STAND_PELVIS_Z)
        d.mocap_quat[self._support] = yaw_q
        d.ctrl[:] = ctrl
        self._pose_avatars()
        if self.config.robot_dynamics:
            warnings = int(sum(w.number for w in d.warning))
            for _ in range(self.n_substeps):
                mujoco.mj_step(m, d)
                if d.ncon:
                    self._count_contacts()
            if int(sum(w.number for w in d.warning)) > warnings:
                bad = [mujoco.mjtWarning(k).name for k, w in enumerate(d.warning) if w.number]
                raise WorldPhysicsError(f"MuJoCo warning at t={self.t:.3f}s: {', '.join(bad)}")
        else:
            d.qpos[:3] = (x, y, STAND_PELVIS_Z)
            d.qpos[3:7] = yaw_q
            d.qpos[self._qadr] = ctrl
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        if self.lidar is not None:
            self.lidar.step(self.t)

    def _pose_avatars(self) -> None:
        for slot, av in enumerate(self.avatars[: len(self.people)]):
            av.pose(self.data, self.keypoints_3d(slot))

    def _count_contacts(self) -> None:
        d = self.data
        now = set()
        for c in d.contact[: d.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if (self.robot_geom[g1] and self.geom_owner[g2] >= 0) or (self.robot_geom[g2] and self.geom_owner[g1] >= 0):
                now.add((min(g1, g2), max(g1, g2)))
        self._contacts += len(now - self._touching)
        self._touching = now

    def move_prop(self, k: int, x: float, y: float, yaw: float = 0.0) -> None:
        """Move prop k of WorldConfig.props (e.g. between trials); (x, y) metres, yaw radians."""
        if not 0 <= k < len(self._props):
            raise WorldError(f"move_prop: prop index {k} outside 0..{len(self._props) - 1}")
        self.data.mocap_pos[self._props[k]] = (x, y, 0.0)
        self.data.mocap_quat[self._props[k]] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
        mujoco.mj_kinematics(self.model, self.data)
        self._obs_cache.clear()
        self._boxes = None

    # --- ground truth ----------------------------------------------------------------------------
    def recording_start(self, i: int) -> float:
        """Scorer only: world time at which person i's recording begins to play (after any delay, walk-in and turn)."""
        r = self._replays[i]
        return float(r.delay + r.walk_s + r.turn_s)

    def keypoints_3d(self, i: int) -> np.ndarray:
        """(133,3) keypoints of person i in the world frame at the current time."""
        kp = self._kp_cache.get(i)
        if kp is None:
            kp = self._kp_cache[i] = self._replays[i].keypoints(self.t)
        return kp

    def observation(self, i: int) -> PersonObservation:
        """What the head camera sees of person i now (projection and ray visibility, cached per step)."""
        ob = self._obs_cache.get(i)
        if ob is None:
            ob = self._obs_cache[i] = observe_person(self, i)
        return ob

    def person_boxes(self) -> dict[int, tuple[np.ndarray, int]]:
        """Person index -> (box of its visible pixels, pixel count) now, from the segmentation (cached per step).

        What the simulated sensors measure from; they hand over only boxes and poses.
        """
        if self._boxes is None:
            self._boxes = self.detector.person_boxes()
        return self._boxes

    def person_for_box(self, xyxy: np.ndarray) -> int | None:
        """Scorer only, never passed to the robot: the person an image box covers now (None: nobody)."""
        match = match_boxes(np.asarray(xyxy, np.float64).reshape(1, 4), reference_boxes(self))
        return match.get(0)

    def base_xy(self) -> np.ndarray:
        """Horizontal position of the robot's pelvis (ground truth)."""
        return self.data.xpos[self._pelvis][:2].copy()

    def _people_xy(self) -> np.ndarray:
        return np.array([self.keypoints_3d(i)[[11, 12], :2].mean(0) for i in range(len(self.people))]).reshape(-1, 2)

    def person_distance(self, i: int) -> float:
        """Scorer only: horizontal distance from the robot's pelvis to person i's mid-hip, metres (ground truth)."""
        return float(np.linalg.norm(self._people_xy()[i] - self.base_xy()))

    def min_person_distance(self) -> float:
        """Scorer only: pelvis-to-mid-hip distance to the nearest person (inf when there is nobody)."""
        if not self.people:
            return float("inf")
        return float(np.min(np.linalg.norm(self._people_xy() - self.base_xy(), axis=1)))

    def contacts(self) -> int:
        """Robot-avatar contacts that began since reset (each touching geom pair counts once per touch)."""
        return self._contacts

    def close(self) -> None:
        """Stop the robot and release rendering contexts (safe to call twice)."""
        self.robot.close()
        if self.camera is not None:
            self.camera.close()
        close_sensor = getattr(self.pose_estimator, "close", None)   # the pixel sensor's MediaPipe graph
        if close_sensor is not None:
            close_sensor()

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
