"""README images: head-camera views (indoor, outdoor) of a person mid-gesture and a third-person view.

    python -m sim.snapshots --out docs/images
    MENAGERIE_ROOT=/path/to/mujoco_menagerie python -m sim.snapshots --out docs/images   # mesh G1 in the 3rd-person view

Writes ``head_indoor.png``, ``head_outdoor.png``, ``head_indoor_sensors.png`` (detector box
and keypoints drawn by confidence) and ``third_person.png``.
"""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from sg.core import skeleton as sk  # noqa: E402
from sg.core.cli import make_parser
from sg.core.types import Track  # noqa: E402
from sim.camera import make_renderer  # noqa: E402
from sim.g1 import menagerie_g1_xml  # noqa: E402
from sim.scene import PropSpec, build_scene  # noqa: E402
from sim.world import PersonSpec, World, WorldConfig  # noqa: E402

_EDGES = [(j, p) for j, p in enumerate(sk.BODY17_PARENTS) if p >= 0] + [
    (o + j, o + p) for o in (sk.LEFT_HAND_OFFSET, sk.RIGHT_HAND_OFFSET) for j, p in enumerate(sk.HAND21_PARENTS) if p >= 0]


def _write(path: Path, rgb: np.ndarray) -> None:
    tmp = path.with_name(path.stem + ".tmp.png")
    if not cv2.imwrite(str(tmp), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"{path}: could not write the image")
    os.replace(tmp, path)


def _mid_gesture(world: World, rec) -> None:
    """Step the world to the middle of the recording's first stroke."""
    start, end = (rec.phases[0] if len(rec.phases) else (0.0, rec.duration))
    while world.t < 0.5 * (start + end):
        world.step()


def _draw_pose(rgb: np.ndarray, box: np.ndarray, kp: np.ndarray) -> np.ndarray:
    img = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    x1, y1, x2, y2 = box.astype(int)
    cv2.rectangle(img, (x1, y1), (x2, y2), (40, 220, 40), 2)
    for a, b in _EDGES:
        if min(kp[a, 2], kp[b, 2]) > 0.3:
            cv2.line(img, tuple(kp[a, :2].astype(int)), tuple(kp[b, :2].astype(int)), (255, 200, 0), 1, cv2.LINE_AA)
    for x, y, c in kp:
        colour = (0, int(255 * c), int(255 * (1 - c)))  # green confident, red occluded/unsure
        cv2.circle(img, (int(x), int(y)), 2, colour, -1, cv2.LINE_AA)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def head_views(out: Path, seed: int) -> tuple[World, object]:
    """Render the two head-camera views (and the sensor overlay); return the indoor world for the 3rd person."""
    from sim.motion.gestures import perform
    from sim.motion.participants import make_pool

    pool = make_pool("live")
    wave = perform(pool[0], "wave", 0)
    phone = perform(pool[1], "phone_call", 0)
    outdoor = World(WorldConfig(variant="outdoor", props=(PropSpec("table", 1.6, 0.9, 0.3),)), seed=seed)
    outdoor.reset([PersonSpec(phone, 2.6, 0.15, facing=-0.2)], seed=seed)
    _mid_gesture(outdoor, phone)
    _write(out / "head_outdoor.png", outdoor.camera.read().rgb)
    outdoor.close()
    indoor = World(WorldConfig(variant="indoor", props=(PropSpec("pillar", 2.5, -1.4),)), seed=seed)
    indoor.reset([PersonSpec(wave, 2.2, 0.05)], seed=seed)
    _mid_gesture(indoor, wave)
    frame = indoor.camera.read()
    _write(out / "head_indoor.png", frame.rgb)
    det = indoor.detector.detect(frame)
    if len(det):
        pose = indoor.pose_estimator.estimate(frame, [Track(1, det.xyxy[0], float(det.score[0]))])[0]
        _write(out / "head_indoor_sensors.png", _draw_pose(frame.rgb, det.xyxy[0], pose.keypoints))
    return indoor, wave


def third_person(out: Path, world: World, width: int = 960, height: int = 540) -> str:
    """A view from beside the robot; the mesh G1 when MENAGERIE_ROOT has it, else our primitive model."""
    mesh = menagerie_g1_xml()
    model, data = world.model, world.data
    used = "primitive"
    if mesh is not None:
        spec, _ = build_scene(world.config.variant, len(world.avatars), world.config.props, width=width,
                              height=height, robot_xml=mesh)
        model = spec.compile()
        data = mujoco.MjData(model)
        data.qpos[:] = world.data.qpos[: model.nq]
        data.mocap_pos[:] = world.data.mocap_pos
        data.mocap_quat[:] = world.data.mocap_quat
        for k in range(model.ngeom):  # copy the avatars' sizes and colours
            name = model.geom(k).name
            if name.startswith("p") and "/" in name:
                j = world.model.geom(name).id
                model.geom_size[k], model.geom_rgba[k] = world.model.geom_size[j], world.model.geom_rgba[j]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)
        used = f"menagerie ({mesh})"
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    model.vis.quality.offsamples = 4
    cam = mujoco.MjvCamera()
    cam.lookat[:] = (1.1, 0.0, 0.85)
    cam.distance, cam.azimuth, cam.elevation = 4.6, -55.0, -16.0
    r = make_renderer(model, width, height)
    r.update_scene(data, camera=cam)
    r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
    _write(out / "third_person.png", r.render())
    r.close()
    return used


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    p = make_parser("python -m sim.snapshots", __doc__.strip().split("\n\n")[0] + " The world: docs/architecture.md.")
    p.add_argument("--out", type=Path, default=Path("docs/images"), help="folder for the PNG files")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed of the overlay image")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    world, _ = head_views(args.out, args.seed)
    used = third_person(args.out, world)
    world.close()
    print(f"wrote {', '.join(sorted(f.name for f in args.out.glob('*.png')))} to {args.out} (third person: {used})")


if __name__ == "__main__":
    main()
