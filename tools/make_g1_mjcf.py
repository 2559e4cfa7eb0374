"""Write our own primitive-geometry Unitree G1 MJCF (assets/g1/g1.xml) from the facts table.

    python tools/make_g1_mjcf.py --facts ../shared/reference/g1/g1_kinematics.json --out assets/g1/g1.xml

The kinematic tree, joint axes and ranges, masses and inertias are copied as numbers from
the facts table; visual geometry is one box per mesh (its axis-aligned bounding box in the
body frame), collision geometry is the MJX primitive collider set. No mesh or XML of the
sources is used.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

# Greeter mount: the factory D435i looks 47.6 deg down (manipulation). A greeter must frame a
# standing adult 1-4 m away, including a hand waved above the head (up to 2.25 m in our pools).
# Pitched 2 deg *up* (-2 deg down), the 42.5 deg vertical field of view spans 0.57-2.12 m of a
# person 2 m away and 0.36-2.34 m at 2.5 m (thighs or knees to a raised hand).
GREETER_PITCH_DEG = -2.0
FOVY_DEG = 42.5  # D435 colour sensor vertical FOV; a 640x480 render then spans 54.9 deg horizontally

# Contact bits: robot collision geoms touch avatars only (the base is carried by a support).
ROBOT_CONTYPE, ROBOT_CONAFFINITY = 2, 4

_VISUAL_RGBA = {"default": "0.70 0.72 0.75 1", "dark": "0.22 0.23 0.25 1", "head": "0.12 0.12 0.14 1"}


def _f(values) -> str:
    return " ".join(f"{float(v):.7g}" for v in values)


def _visual_rgba(body: str, mesh: str) -> str:
    if mesh in ("head_link",):
        return _VISUAL_RGBA["head"]
    if "knee" in body or "elbow" in body or "wrist" in body or "logo" in mesh:
        return _VISUAL_RGBA["dark"]
    return _VISUAL_RGBA["default"]


def _camera_xyaxes(pitch_down_rad: float) -> str:
    """MuJoCo cameras look along -z with +y up: x = right, y = up of a camera pitched down."""
    s, c = math.sin(pitch_down_rad), math.cos(pitch_down_rad)
    return _f([0, -1, 0, s, 0, c])


def build_xml(facts: dict) -> str:
    """Return the MJCF text of the G1 model."""
    bodies = facts["bodies"]
    colliders: dict[str, list[dict]] = {}
    for g in facts["mjx_primitive_colliders"]["geoms"]:
        if g.get("class") == "foot_box":
            continue  # only used by MJX foot-foot pairs
        colliders.setdefault(g["body"], []).append(g)
    children: dict[str, list[dict]] = {}
    for b in bodies:
        children.setdefault(b["parent"], []).append(b)
    cam = facts["head_camera"]

    lines: list[str] = []
    out = lines.append

    def geom_attrs(g: dict) -> str:
        attrs = f'type="{g["type"]}" size="{_f(g["size"])}"'
        if g.get("fromto"):
            attrs += f' fromto="{_f(g["fromto"])}"'
        else:
            attrs += f' pos="{_f(g.get("pos", [0, 0, 0]))}" quat="{_f(g.get("quat", [1, 0, 0, 0]))}"'
        return attrs

    def emit(b: dict, depth: int) -> None:
        ind = "  " * depth
        cls = ' childclass="g1"' if b["parent"] == "world" else ""
        out(f'{ind}<body name="{b["name"]}"{cls} pos="{_f(b["pos"])}" quat="{_f(b["quat"])}">')
        j = b["joint"]
        if j["type"] == "free":
            out(f'{ind}  <freejoint name="{j["name"]}"/>')
        else:
            lo, hi = j["range_rad"]
            flo, fhi = j["actuatorfrcrange_Nm"]
            out(
                f'{ind}  <joint name="{j["name"]}" type="hinge" axis="{_f(j["axis"])}" range="{_f([lo, hi])}" '
                f'actuatorfrcrange="{_f([flo, fhi])}" armature="{j.get("armature", 0.01):.6g}" '
                f'frictionloss="{j.get("frictionloss", 0.3):.6g}" damping="{j.get("damping", 0.0):.6g}"/>'
            )
        inr = b["inertial"]
        out(
            f'{ind}  <inertial pos="{_f(inr["pos"])}" quat="{_f(inr["quat"])}" mass="{inr["mass_kg"]:.7g}" '
            f'diaginertia="{_f(inr["diaginertia_kgm2"])}"/>'
        )
        for m in b["mesh_geoms"]:
            if m["role"] != "visual":
                continue
            box = m["aabb_in_body_frame"]
            # The AABB is in the body frame already (mesh geom pos/quat applied by the facts parser).
            out(
                f'{ind}  <geom name="{b["name"]}_{m["mesh"]}_visual" class="visual" type="box" '
                f'pos="{_f(box["center"])}" size="{_f(box["half_extents"])}" rgba="{_visual_rgba(b["name"], m["mesh"])}"/>'
            )
        for k, g in enumerate(p for p in b["primitive_geoms"] if p["role"] == "visual"):
            out(f'{ind}  <geom name="{b["name"]}_visual{k}" class="visual" {geom_attrs(g)} rgba="{_VISUAL_RGBA["dark"]}"/>')
        for g in colliders.get(b["name"], []):
            out(f'{ind}  <geom name="{g["name"]}" class="collision" {geom_attrs(g)}/>')
        for k, g in enumerate(p for p in b["primitive_geoms"] if p["role"] == "collision"):
            out(f'{ind}  <geom name="{b["name"]}_foot{k}" class="collision" {geom_attrs(g)}/>')
        for s in b.get("sites", []):
            out(f'{ind}  <site name="{s["name"]}" pos="{_f(s["pos"])}" quat="{_f(s["quat"])}" size="{_f(s["size"])}"/>')
        if b["name"] == cam["parent_link"]:
            pos = _f(cam["xyz_in_parent_m"])
            factory_pitch = cam["rpy_in_parent_rad"][1]
            out(
                f'{ind}  <camera name="head_cam_factory" pos="{pos}" xyaxes="{_camera_xyaxes(factory_pitch)}" '
                f'fovy="{FOVY_DEG}"/>'
            )
            out(
                f'{ind}  <camera name="head_cam" pos="{pos}" xyaxes="{_camera_xyaxes(math.radians(GREETER_PITCH_DEG))}" '
                f'fovy="{FOVY_DEG}"/>'
            )
            out(f'{ind}  <site name="head_cam_site" pos="{pos}" size="0.01"/>')
        for c in children.get(b["name"], []):
            emit(c, depth + 1)
        out(f"{ind}</body>")

    head = [
        "<!-- Unitree G1 29-DoF (g1_29dof_rev_1_0), our own primitive-geometry model.",
        "     Generated by tools/make_g1_mjcf.py from shared/reference/g1/g1_kinematics.json;",
        "     kinematics and inertials: MuJoCo Menagerie unitree_g1 / unitree_ros (BSD-3-Clause, Unitree Robotics).",
        "     See assets/g1/README.md for what is approximated. -->",
        '<mujoco model="g1_primitive">',
        '  <compiler angle="radian" autolimits="true"/>',
        '  <option integrator="implicitfast" timestep="0.002"/>',
        "  <default>",
        '    <default class="g1">',
        '      <position kp="500" dampratio="1" inheritrange="1"/>',
        '      <default class="visual">',
        '        <geom group="2" contype="0" conaffinity="0" density="0"/>',
        "      </default>",
        '      <default class="collision">',
        f'        <geom group="3" contype="{ROBOT_CONTYPE}" conaffinity="{ROBOT_CONAFFINITY}" density="0" rgba="0.8 0.3 0.3 0.4"/>',
        "      </default>",
        "    </default>",
        "  </default>",
        "  <worldbody>",
    ]
    lines.extend(head)
    emit(children["world"][0], 2)
    out("  </worldbody>")
    out("  <actuator>")
    for a in facts["actuators_g1_xml"]:
        out(f'    <position class="g1" name="{a["name"]}" joint="{a["joint"]}"/>')
    out("  </actuator>")
    stand = facts["summary"]["stand_keyframe"]
    out("  <keyframe>")
    out(f'    <key name="stand" qpos="{_f(stand["qpos"])}" ctrl="{_f(stand["ctrl"])}"/>')
    out("  </keyframe>")
    out("</mujoco>")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--facts", type=Path, default=Path(__file__).resolve().parents[1] / "../shared/reference/g1/g1_kinematics.json",
                   help="the G1 facts table (g1_kinematics.json) to read")
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "assets/g1/g1.xml",
                   help="where to write the MJCF (written atomically)")
    args = p.parse_args(argv)
    try:
        facts = json.loads(args.facts.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SystemExit(f"{args.facts}: cannot read the facts table: {e}")
    xml = build_xml(facts)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=args.out.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(xml)
    os.replace(tmp, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
