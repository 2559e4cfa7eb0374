"""Joint maps: which joint of a rig gives which COCO-WholeBody keypoint (``rigs/*.toml``), and preset detection.

A joint map is a TOML file (schema in docs/importing.md)::

    name = "cmu"
    description = "..."
    detect = ["LHipJoint", "LowerBack"]     # all present in a file: this preset fits it

    [keypoints]                             # COCO-WholeBody name (or index "91") = joint name(s)
    left_shoulder = "LeftArm"
    left_hand_index4 = ["LeftHandIndex4", "LeftHandIndex3/end"]   # alternatives, first found wins

    [frames]                                # joints whose rotation carries the rigid templates
    head = "Head"
    left_eye = "LeftEye"                    # optional: the face template is fitted to the eyes

A joint name matches a file's joint exactly or after a namespace prefix (``mixamorig:LeftArm``).
``<joint>/end`` names the End Site of a joint.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from sg.core import skeleton as sk
from sim.motion.importers import MotionImportError, read_input

RIGS_DIR = Path(__file__).with_name("rigs")
# Keypoints every joint map must give: the limbs the avatar and the recognizer stand on.
REQUIRED_KEYPOINTS = ("left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
                      "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle")
FRAME_KEYS = ("head", "left_eye", "right_eye", "left_hand", "right_hand", "left_foot", "right_foot")
_DEFAULT_FRAMES = {"left_hand": "left_wrist", "right_hand": "right_wrist", "left_foot": "left_ankle",
                   "right_foot": "right_ankle"}
FINGER_NAMES = tuple(n for n in sk.HAND21_NAMES if n != "wrist")


@dataclass(frozen=True)
class RigMap:
    """A parsed joint map: COCO-WholeBody index -> candidate joint names, template frame joints."""

    name: str
    path: str
    description: str
    detect: tuple[str, ...]
    keypoints: dict[int, tuple[str, ...]]
    frames: dict[str, tuple[str, ...]] = field(default_factory=dict)


@dataclass(frozen=True)
class ResolvedRig:
    """A joint map applied to one file: keypoint index -> joint index, and the frame joints."""

    rig: RigMap
    keypoints: dict[int, int]                 # COCO-WholeBody index -> file joint index (found only)
    frames: dict[str, int]                    # FRAME_KEYS -> file joint index (found only)
    hands: dict[str, str]                     # "left"/"right" -> "mapped" or "posed-from-wrist"
    unmapped: list[str]                       # optional keypoints and frames the map names but the file lacks


def _fail(path: str, fieldname: str, message: str) -> MotionImportError:
    return MotionImportError(f"{path}: field '{fieldname}': {message}")


def _names(value: object, path: str, fieldname: str) -> tuple[str, ...]:
    if isinstance(value, str) and value:
        return (value,)
    if isinstance(value, list) and value and all(isinstance(v, str) and v for v in value):
        return tuple(value)
    raise _fail(path, fieldname, f"must be a joint name or a list of joint names, got {value!r}")


def keypoint_index(key: str) -> int | None:
    """The COCO-WholeBody index of a keypoint name (``left_wrist``, ``face_30``) or index string (``"91"``)."""
    if key.isdigit():
        k = int(key)
        return k if 0 <= k < sk.NUM_WHOLEBODY else None
    try:
        return sk.WHOLEBODY_NAMES.index(key)
    except ValueError:
        return None


def load_rig(path: str | os.PathLike) -> RigMap:
    """Read a joint-map TOML file; raise MotionImportError naming the file and field."""
    source = str(path)
    text = read_input(path, "joint-map file")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MotionImportError(f"{source}: not valid TOML ({exc})") from None
    name = data.get("name", Path(path).stem)
    if not isinstance(name, str) or not name:
        raise _fail(source, "name", f"must be a non-empty string, got {name!r}")
    detect = data.get("detect", [])
    if not isinstance(detect, list) or not all(isinstance(d, str) for d in detect):
        raise _fail(source, "detect", f"must be a list of joint names, got {detect!r}")
    table = data.get("keypoints")
    if not isinstance(table, dict) or not table:
        raise _fail(source, "keypoints", "missing or empty (a table of COCO-WholeBody keypoint = joint name)")
    keypoints: dict[int, tuple[str, ...]] = {}
    for key, value in table.items():
        index = keypoint_index(key)
        if index is None:
            raise _fail(source, f"keypoints.{key}", "not a COCO-WholeBody keypoint name or index 0..132 "
                                                    "(names: sg.core.skeleton.WHOLEBODY_NAMES)")
        keypoints[index] = _names(value, source, f"keypoints.{key}")
    missing = [k for k in REQUIRED_KEYPOINTS if sk.WHOLEBODY_NAMES.index(k) not in keypoints]
    if missing:
        raise _fail(source, f"keypoints.{missing[0]}", "missing (required: " + ", ".join(REQUIRED_KEYPOINTS) + ")")
    frames_table = data.get("frames", {})
    if not isinstance(frames_table, dict) or "head" not in frames_table:
        raise _fail(source, "frames.head", "missing (the joint whose rotation carries the face template)")
    frames: dict[str, tuple[str, ...]] = {}
    for key, value in frames_table.items():
        if key not in FRAME_KEYS:
            raise _fail(source, f"frames.{key}", f"unknown frame; known: {', '.join(FRAME_KEYS)}")
        frames[key] = _names(value, source, f"frames.{key}")
    for key, kp in _DEFAULT_FRAMES.items():
        frames.setdefault(key, keypoints[sk.WHOLEBODY_NAMES.index(kp)])
    description = data.get("description", "")
    return RigMap(name=name, path=source, description=str(description), detect=tuple(detect),
                  keypoints=keypoints, frames=frames)


def presets() -> list[RigMap]:
    """The shipped joint maps, by file name."""
    return [load_rig(p) for p in sorted(RIGS_DIR.glob("*.toml"))]


def _lookup(joint_names: list[str]) -> dict[str, int]:
    """Name -> index, each joint also under its name without a namespace prefix (``mixamorig:``)."""
    table: dict[str, int] = {}
    for i, name in enumerate(joint_names):
        table.setdefault(name, i)
    for i, name in enumerate(joint_names):
        head, sep, tail = name.partition("/")
        table.setdefault(head.rsplit(":", 1)[-1] + sep + tail, i)
    return table


def _find(candidates: tuple[str, ...], table: dict[str, int]) -> int | None:
    return next((table[c] for c in candidates if c in table), None)


def resolve(rig: RigMap, joint_names: list[str], source: str) -> ResolvedRig:
    """Apply ``rig`` to a file's joints; raise MotionImportError naming the file, the map and the missing joint."""
    table = _lookup(joint_names)
    where = f"{source}: rig {rig.name!r} ({rig.path})"
    found: dict[int, int] = {}
    unmapped: list[str] = []
    for index, candidates in rig.keypoints.items():
        joint = _find(candidates, table)
        if joint is not None:
            found[index] = joint
        elif sk.WHOLEBODY_NAMES[index] in REQUIRED_KEYPOINTS:
            raise MotionImportError(f"{where}: joint {' or '.join(map(repr, candidates))} for "
                                    f"{sk.WHOLEBODY_NAMES[index]} is not in the file")
        else:
            unmapped.append(sk.WHOLEBODY_NAMES[index])
    frames: dict[str, int] = {}
    for key, candidates in rig.frames.items():
        joint = _find(candidates, table)
        if joint is not None:
            frames[key] = joint
        elif key in ("head", "left_hand", "right_hand", "left_foot", "right_foot"):
            raise MotionImportError(f"{where}: joint {' or '.join(map(repr, candidates))} for frames.{key} "
                                    "is not in the file")
        else:
            unmapped.append(f"frames.{key}")
    if ("left_eye" in frames) != ("right_eye" in frames):
        frames.pop("left_eye", None)
        frames.pop("right_eye", None)
    hands: dict[str, str] = {}
    for side, offset in (("left", sk.LEFT_HAND_OFFSET), ("right", sk.RIGHT_HAND_OFFSET)):
        fingers = [offset + 1 + k for k in range(20)]
        named = [k for k in fingers if k in rig.keypoints]
        have = [k for k in named if k in found]
        if named and len(have) == len(fingers):
            hands[side] = "mapped"
            continue
        if have and named:
            lacking = next(k for k in fingers if k not in found)
            what = " or ".join(map(repr, rig.keypoints.get(lacking, ("(unmapped)",))))
            raise MotionImportError(f"{where}: the {side} hand has {len(have)} of 20 finger joints; joint {what} "
                                    f"for {sk.WHOLEBODY_NAMES[lacking]} is not in the file (a hand is mapped "
                                    "whole or posed from the wrist)")
        for k in have:
            found.pop(k)
        hands[side] = "posed-from-wrist"
    return ResolvedRig(rig=rig, keypoints=found, frames=frames, hands=hands, unmapped=unmapped)


def _detect_reason(rig: RigMap, table: dict[str, int]) -> str | None:
    """None when ``rig`` fits the file's joints, else the first missing joint."""
    for name in rig.detect:
        if name not in table:
            return f"no joint {name!r}"
    for kp in REQUIRED_KEYPOINTS:
        candidates = rig.keypoints[sk.WHOLEBODY_NAMES.index(kp)]
        if _find(candidates, table) is None:
            return f"no joint {candidates[0]!r} for {kp}"
    if _find(rig.frames["head"], table) is None:
        return f"no joint {rig.frames['head'][0]!r} for frames.head"
    return None


def detect_rig(joint_names: list[str], source: str, candidates: list[RigMap] | None = None) -> RigMap:
    """The shipped preset whose joints the file has (most keypoints found wins); error naming each miss."""
    candidates = presets() if candidates is None else candidates
    table = _lookup(joint_names)
    fits, misses = [], []
    for rig in candidates:
        reason = _detect_reason(rig, table)
        if reason is None:
            fits.append(rig)
        else:
            misses.append(f"{rig.name}: {reason}")
    if not fits:
        raise MotionImportError(f"{source}: no joint-map preset fits its joints ({'; '.join(misses)}); "
                                "write one and pass --rig FILE.toml (docs/importing.md)")
    return max(fits, key=lambda r: (sum(_find(c, table) is not None for c in r.keypoints.values()), r.name))
