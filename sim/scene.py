"""Scene building with MjSpec: the G1, floor, sky, lights (indoor or outdoor), props, avatar slots.

Props and avatars are mocap bodies, so a world can move, resize and recolour them between
trials without recompiling the model.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from dataclasses import dataclass  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from sim.avatar import AVATAR_GROUP, AvatarGeoms  # noqa: E402
from sim.g1 import G1_XML, PELVIS, STAND_PELVIS_Z  # noqa: E402

SUPPORT_BODY = "g1_support"
PROP_GROUP = 0
PROP_KINDS = ("table", "pillar", "screen")
AVATAR_KINDS = ("capsule", "mesh")


class SceneError(ValueError):
    """A scene description is invalid (unknown variant or prop kind)."""


@dataclass(frozen=True)
class PropSpec:
    """A static occluder: ``kind`` one of PROP_KINDS, placed at (x, y) metres with yaw radians."""

    kind: str
    x: float
    y: float
    yaw: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in PROP_KINDS:
            raise SceneError(f"PropSpec.kind: unknown prop {self.kind!r}; known: {', '.join(PROP_KINDS)}")


# kind -> list of (geom type, size, local pos, rgba)
_PROP_GEOMS = {
    "table": [(mujoco.mjtGeom.mjGEOM_BOX, [0.4, 0.6, 0.025], [0, 0, 0.75], [0.55, 0.38, 0.22, 1]),
              (mujoco.mjtGeom.mjGEOM_BOX, [0.03, 0.03, 0.36], [0.34, 0.54, 0.37], [0.3, 0.3, 0.3, 1]),
              (mujoco.mjtGeom.mjGEOM_BOX, [0.03, 0.03, 0.36], [-0.34, 0.54, 0.37], [0.3, 0.3, 0.3, 1]),
              (mujoco.mjtGeom.mjGEOM_BOX, [0.03, 0.03, 0.36], [0.34, -0.54, 0.37], [0.3, 0.3, 0.3, 1]),
              (mujoco.mjtGeom.mjGEOM_BOX, [0.03, 0.03, 0.36], [-0.34, -0.54, 0.37], [0.3, 0.3, 0.3, 1])],
    "pillar": [(mujoco.mjtGeom.mjGEOM_CYLINDER, [0.2, 1.5, 0], [0, 0, 1.5], [0.85, 0.85, 0.82, 1])],
    "screen": [(mujoco.mjtGeom.mjGEOM_BOX, [0.03, 0.5, 0.8], [0, 0, 0.8], [0.35, 0.45, 0.40, 1])],
}

_VARIANTS = {
    # sky top/bottom, floor colours, ambient, headlight, lights: (pos, dir, diffuse, directional)
    "indoor": dict(sky=([0.75, 0.74, 0.70], [0.55, 0.53, 0.50]), floor=([0.62, 0.58, 0.52], [0.55, 0.51, 0.46]),
                   ambient=0.25, lights=[([0, 0, 3.0], [0.3, 0, -1], [0.55, 0.52, 0.46], False),
                                         ([3.0, 1.5, 3.0], [0, 0, -1], [0.45, 0.43, 0.38], False)]),
    "outdoor": dict(sky=([0.45, 0.65, 0.92], [0.85, 0.90, 0.95]), floor=([0.42, 0.50, 0.33], [0.38, 0.46, 0.30]),
                    ambient=0.35, lights=[([0, 0, 10.0], [0.4, 0.3, -1], [0.85, 0.82, 0.75], True)]),
}
VARIANTS = tuple(_VARIANTS)


def build_scene(variant: str, n_avatars: int, props: tuple[PropSpec, ...] = (), *, width: int = 640,
                height: int = 480, robot_xml: str | os.PathLike = G1_XML,
                avatar: str = "capsule") -> tuple[mujoco.MjSpec, list[AvatarGeoms]]:
    """An MjSpec holding the G1 (pelvis welded to a mocap support), floor, sky, lights, props and avatar slots.

    ``avatar``: "capsule" (the capsules are what the camera sees) or "mesh" (a skinned MakeHuman mesh on
    the same mocap bodies is what it sees; the capsules stay, nearly transparent, for contacts and rays).
    """
    if variant not in _VARIANTS:
        raise SceneError(f"WorldConfig.variant: unknown variant {variant!r}; known: {', '.join(VARIANTS)}")
    if avatar not in AVATAR_KINDS:
        raise SceneError(f"WorldConfig.avatar: unknown avatar {avatar!r}; known: {', '.join(AVATAR_KINDS)}")
    v = _VARIANTS[variant]
    spec = mujoco.MjSpec.from_file(str(robot_xml))
    q = spec.visual.quality
    q.offsamples, q.numslices, q.numstacks = 0, 12, 6  # software GL (llvmpipe) renders several times faster without multisampling and with coarse slices
    spec.visual.global_.offwidth = max(width, 640)
    spec.visual.global_.offheight = max(height, 480)
    spec.visual.headlight.ambient = [v["ambient"]] * 3
    spec.visual.headlight.diffuse = [0.25] * 3
    spec.visual.map.znear = 0.02
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                     rgb1=v["sky"][0], rgb2=v["sky"][1], width=256, height=256)
    spec.add_texture(name="floor", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                     rgb1=v["floor"][0], rgb2=v["floor"][1], width=256, height=256)
    mat = spec.add_material(name="floor")
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "floor"
    mat.texrepeat = [8, 8]
    wb = spec.worldbody
    # A plane's third size is its rendering grid spacing: at 0.1 m the 60 m floor is 360,000 quads, which cost
    # llvmpipe 6 ms of a 16 ms head-camera frame and 2 ms of the segmentation pass; at 0.5 m the image
    # differs by 0.2 grey levels on average (the spot lights' per-vertex shading).
    wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[30, 30, 0.5], material="floor",
                contype=1, conaffinity=1, group=PROP_GROUP)
    if variant == "indoor":
        for name, pos, size in (("wall_back", [7.0, 0, 1.5], [0.05, 7, 1.5]), ("wall_left", [1.5, 5.0, 1.5], [6, 0.05, 1.5]),
                                ("wall_right", [1.5, -5.0, 1.5], [6, 0.05, 1.5])):
            wb.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, pos=pos, size=size, rgba=[0.82, 0.80, 0.76, 1],
                        contype=0, conaffinity=0, group=PROP_GROUP)
    for k, (pos, direction, diffuse, directional) in enumerate(v["lights"]):
        light = wb.add_light(name=f"light{k}", pos=pos, dir=direction, diffuse=diffuse, castshadow=False)
        light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL if directional else mujoco.mjtLightType.mjLIGHT_SPOT
        if not directional:
            light.cutoff = 80.0
            light.attenuation = [1.0, 0.0, 0.0]

    support = wb.add_body(name=SUPPORT_BODY, mocap=True, pos=[0, 0, STAND_PELVIS_Z])
    support.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.01, 0, 0], contype=0, conaffinity=0, group=5)
    weld = spec.add_equality(name="pelvis_support", type=mujoco.mjtEq.mjEQ_WELD, name1=SUPPORT_BODY, name2=PELVIS,
                             objtype=mujoco.mjtObj.mjOBJ_BODY)
    weld.solref = [0.01, 1.0]

    for k, prop in enumerate(props):
        body = wb.add_body(name=f"prop{k}", mocap=True, pos=[prop.x, prop.y, 0.0],
                           quat=[np.cos(prop.yaw / 2), 0, 0, np.sin(prop.yaw / 2)])
        for j, (kind, size, pos, rgba) in enumerate(_PROP_GEOMS[prop.kind]):
            body.add_geom(name=f"prop{k}_{j}", type=kind, size=size, pos=pos, rgba=rgba, contype=0, conaffinity=0,
                          group=PROP_GROUP)
    avatars = [AvatarGeoms.add_to_spec(spec, f"p{i}/", twist=avatar == "mesh") for i in range(n_avatars)]
    if avatar == "mesh":
        from sim.humans.asset import load_human_mesh
        from sim.humans.skin import HumanSkin

        mesh = load_human_mesh()
        for av in avatars:
            av.skin = HumanSkin.add_to_spec(spec, av.prefix, mesh, AVATAR_GROUP)
    return spec, avatars
