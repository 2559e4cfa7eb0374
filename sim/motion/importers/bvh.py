"""BVH files: the parser, forward kinematics from the file's own hierarchy, and the import to 133 keypoints.

What is read: ``HIERARCHY`` with ``ROOT``/``JOINT``/``End Site`` blocks, each with ``OFFSET`` and
(joints) ``CHANNELS n`` naming any of ``Xposition Yposition Zposition Xrotation Yrotation Zrotation``
in any order; then ``MOTION`` with ``Frames:``, ``Frame Time:`` and one line of numbers per frame.
Rotations are degrees; a joint's rotation is the product of its rotation channels in the order
listed (intrinsic axes: ``Zrotation Xrotation Yrotation`` is Rz @ Rx @ Ry). A joint's position
channels replace the matching components of its OFFSET (the usual convention for a root). End
Sites become pseudo-joints named ``<parent>/end`` so that a joint map can name a finger tip.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from sg.core import skeleton as sk
from sim.motion.importers import MotionImportError, read_input
from sim.motion.importers.frame import (MIRROR_X, SMOOTHER_PARAMS, UNIT_SCALES, UP_ROTATIONS, guess_units, guess_up,
                                        resample, smooth, to_participant_frame)
from sim.motion.importers.rigs import RigMap, ResolvedRig, detect_rig, load_rig, resolve
from sim.motion.importers.templates import (FACE_TEMPLATE, FOOT_TEMPLATE, HAND_TEMPLATE, HEAD_PIVOT_FRACTION, body_axes,
                                            face_points, face_points_fitted, foot_local, hand_axes, hand_local,
                                            palm_hint)

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
END_SUFFIX = "/end"


@dataclass
class BvhJoint:
    """One joint (or End Site) of the hierarchy."""

    name: str
    parent: int                                   # index into BvhClip.joints, -1 for a root
    offset: np.ndarray                            # (3,) in file units
    channels: list[str] = field(default_factory=list)
    first_channel: int = 0                        # column of its first channel in the motion data
    line: int = 0                                 # where it is declared, for messages

    @property
    def is_end_site(self) -> bool:
        return self.name.endswith(END_SUFFIX)


@dataclass
class BvhClip:
    """A parsed BVH file: the hierarchy and the (T, C) channel values."""

    source: str
    joints: list[BvhJoint]
    frame_time: float
    motion: np.ndarray                            # (T, C) float64, file units and degrees

    @property
    def names(self) -> list[str]:
        """Joint names in file order (End Sites as ``<parent>/end``)."""
        return [j.name for j in self.joints]

    @property
    def fps(self) -> float:
        """Frames per second from ``Frame Time`` (snapped to a whole rate when the file rounded it: 0.0083333 s is 120)."""
        fps = 1.0 / self.frame_time
        return float(round(fps)) if abs(fps - round(fps)) < 1e-4 * fps else fps

    @property
    def num_frames(self) -> int:
        """Number of frames T."""
        return int(self.motion.shape[0])


class _Tokens:
    """Whitespace tokens with their line numbers, so errors can say where."""

    def __init__(self, text: str, source: str):
        self.source = source
        self.items: list[tuple[str, int]] = []
        self.lines = text.splitlines()
        for number, line in enumerate(self.lines, start=1):
            self.items.extend((tok, number) for tok in line.split())
        self.pos = 0

    def fail(self, message: str, line: int | None = None) -> MotionImportError:
        if line is None:
            line = self.items[min(self.pos, len(self.items) - 1)][1] if self.items else 1
        return MotionImportError(f"{self.source}: line {line}: {message}")

    def next(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            raise self.fail(f"file ends where {what} was expected", len(self.lines))
        item = self.items[self.pos]
        self.pos += 1
        return item

    def expect(self, word: str) -> int:
        tok, line = self.next(repr(word))
        if tok != word:
            raise self.fail(f"expected {word!r}, got {tok!r}", line)
        return line

    def number(self, what: str) -> float:
        tok, line = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            raise self.fail(f"{what}: not a number: {tok!r}", line) from None
        if not math.isfinite(value):
            raise self.fail(f"{what}: not finite: {tok!r}", line)
        return value


def _parse_joint(tokens: _Tokens, joints: list[BvhJoint], name: str, parent: int, line: int, counter: list[int]) -> None:
    index = len(joints)
    joint = BvhJoint(name=name, parent=parent, offset=np.zeros(3), line=line)
    joints.append(joint)
    tokens.expect("{")
    seen_offset = False
    while True:
        tok, tline = tokens.next("a joint's OFFSET, CHANNELS, JOINT, End Site or '}'")
        if tok == "}":
            break
        if tok == "OFFSET":
            joint.offset = np.array([tokens.number(f"OFFSET of {name}") for _ in range(3)])
            seen_offset = True
        elif tok == "CHANNELS":
            count_tok, cline = tokens.next("the channel count")
            if not count_tok.isdigit() or int(count_tok) > 6:
                raise tokens.fail(f"CHANNELS of {name}: bad channel count {count_tok!r}", cline)
            channels = [tokens.next("a channel name")[0] for _ in range(int(count_tok))]
            bad = [c for c in channels if c not in CHANNEL_NAMES]
            if bad or len(set(channels)) != len(channels):
                raise tokens.fail(f"CHANNELS of {name}: {bad or channels} (known: {', '.join(CHANNEL_NAMES)}, "
                                  "each at most once)", cline)
            joint.channels = channels
            joint.first_channel = counter[0]
            counter[0] += len(channels)
        elif tok == "JOINT":
            child, cline = tokens.next("a joint name")
            _parse_joint(tokens, joints, child, index, cline, counter)
        elif tok == "End":
            tokens.expect("Site")
            end = BvhJoint(name=_end_name(name, joints), parent=index, offset=np.zeros(3), line=tline)
            joints.append(end)
            tokens.expect("{")
            tokens.expect("OFFSET")
            end.offset = np.array([tokens.number(f"End Site OFFSET of {name}") for _ in range(3)])
            tokens.expect("}")
        else:
            raise tokens.fail(f"joint {name}: unexpected {tok!r}", tline)
    if not seen_offset:
        raise tokens.fail(f"joint {name}: no OFFSET", line)


def _end_name(parent: str, joints: list[BvhJoint]) -> str:
    base = parent + END_SUFFIX
    taken = {j.name for j in joints}
    if base not in taken:
        return base
    k = 2
    while f"{base}{k}" in taken:
        k += 1
    return f"{base}{k}"


def parse_bvh(path: str | os.PathLike) -> BvhClip:
    """Read a BVH file; raise MotionImportError naming the file and line of anything malformed."""
    source = str(path)
    text = read_input(path, errors="replace")
    tokens = _Tokens(text, source)
    tok, line = tokens.next("HIERARCHY")
    if tok != "HIERARCHY":
        raise tokens.fail(f"not a BVH file: expected 'HIERARCHY', got {tok!r}", line)
    joints: list[BvhJoint] = []
    counter = [0]
    while True:
        tok, line = tokens.next("ROOT or MOTION")
        if tok == "ROOT":
            name, nline = tokens.next("the root's name")
            _parse_joint(tokens, joints, name, -1, nline, counter)
        elif tok == "MOTION":
            break
        else:
            raise tokens.fail(f"expected 'ROOT' or 'MOTION', got {tok!r}", line)
    if not joints:
        raise tokens.fail("no ROOT joint in HIERARCHY", line)
    names = [j.name for j in joints]
    duplicate = next((n for n in names if names.count(n) > 1), None)
    if duplicate:
        raise tokens.fail(f"joint name {duplicate!r} is used twice", joints[names.index(duplicate, names.index(duplicate) + 1)].line)
    tokens.expect("Frames:")
    frames_value = tokens.number("Frames")
    if frames_value < 1 or frames_value != int(frames_value):
        raise tokens.fail(f"Frames: must be a whole number >= 1, got {frames_value:g}")
    frames_line = tokens.items[tokens.pos - 1][1]
    tokens.expect("Frame")
    tokens.expect("Time:")
    frame_time = tokens.number("Frame Time")
    if frame_time <= 0:
        raise tokens.fail(f"Frame Time: must be > 0, got {frame_time:g}")
    time_line = tokens.items[tokens.pos - 1][1]
    width = counter[0]
    rows = []
    for number in range(time_line + 1, len(tokens.lines) + 1):
        fields = tokens.lines[number - 1].split()
        if not fields:
            continue
        if len(fields) != width:
            raise tokens.fail(f"frame {len(rows)}: expected {width} channel values (the HIERARCHY's channels), got {len(fields)}", number)
        try:
            row = np.array([float(f) for f in fields])
        except ValueError:
            bad = next(f for f in fields if not _is_float(f))
            raise tokens.fail(f"frame {len(rows)}: not a number: {bad!r}", number) from None
        if not np.all(np.isfinite(row)):
            raise tokens.fail(f"frame {len(rows)}: non-finite channel value", number)
        rows.append(row)
    if len(rows) != int(frames_value):
        raise tokens.fail(f"Frames: says {int(frames_value)}, the file has {len(rows)} frame lines", frames_line)
    motion = np.stack(rows) if width else np.zeros((len(rows), 0))
    return BvhClip(source=source, joints=joints, frame_time=frame_time, motion=motion)


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def format_bvh(clip: BvhClip) -> str:
    """The BVH text of a clip (hierarchy in joint order, one motion line per frame); parse_bvh reads it back."""
    children: dict[int, list[int]] = {}
    for k, joint in enumerate(clip.joints):
        children.setdefault(joint.parent, []).append(k)
    lines = ["HIERARCHY"]
    emitted: list[int] = []

    def emit(k: int, depth: int) -> None:
        joint, pad = clip.joints[k], "  " * depth
        emitted.append(k)
        offset = " ".join(f"{v:.6f}" for v in joint.offset)
        if joint.is_end_site:
            lines.extend([f"{pad}End Site", f"{pad}{{", f"{pad}  OFFSET {offset}", f"{pad}}}"])
            return
        lines.extend([f"{pad}{'ROOT' if joint.parent < 0 else 'JOINT'} {joint.name}", f"{pad}{{", f"{pad}  OFFSET {offset}"])
        if joint.channels:
            lines.append(f"{pad}  CHANNELS {len(joint.channels)} {' '.join(joint.channels)}")
        for child in children.get(k, []):
            emit(child, depth + 1)
        lines.append(f"{pad}}}")

    for root in children.get(-1, []):
        emit(root, 0)
    lines.extend(["MOTION", f"Frames: {clip.num_frames}", f"Frame Time: {clip.frame_time:.8f}"])
    # Motion columns follow the order the hierarchy was written in (depth first), whatever the list order.
    order = [c for k in emitted for c in range(clip.joints[k].first_channel,
                                              clip.joints[k].first_channel + len(clip.joints[k].channels))]
    lines.extend(" ".join(f"{v:.6f}" for v in row[order]) for row in clip.motion)
    return "\n".join(lines) + "\n"


def forward_kinematics(clip: BvhClip, rest: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Global positions (T, J, 3) in file units and rotations (T, J, 3, 3) of every joint and End Site.

    ``rest=True`` gives the one-frame rest pose: every channel zero, so every global rotation is the
    identity and the joints sit at their OFFSETs.
    """
    motion = np.zeros((1, clip.motion.shape[1])) if rest else clip.motion
    n = motion.shape[0]
    num = len(clip.joints)
    positions = np.zeros((n, num, 3))
    rotations = np.zeros((n, num, 3, 3))
    for k, joint in enumerate(clip.joints):
        translation = np.tile(joint.offset, (n, 1))
        axes, angle_columns = "", []
        for c, channel in enumerate(joint.channels):
            column = joint.first_channel + c
            if channel.endswith("position"):
                if not rest:
                    translation[:, "XYZ".index(channel[0])] = motion[:, column]
            else:
                axes += channel[0]
                angle_columns.append(column)
        if axes:
            local = Rotation.from_euler(axes, motion[:, angle_columns], degrees=True).as_matrix()
        else:
            local = np.broadcast_to(np.eye(3), (n, 3, 3))
        if joint.parent < 0:
            positions[:, k] = translation
            rotations[:, k] = local
        else:
            parent_rot = rotations[:, joint.parent]
            positions[:, k] = positions[:, joint.parent] + np.einsum("tij,tj->ti", parent_rot, translation)
            rotations[:, k] = parent_rot @ local
    return positions, rotations


def _rig_for(clip: BvhClip, rig: "str | os.PathLike | RigMap | None") -> tuple[RigMap, str]:
    if rig is None:
        return detect_rig(clip.names, clip.source), "detected from joint names"
    if isinstance(rig, RigMap):
        return rig, "given"
    return load_rig(rig), "given (--rig)"


def import_bvh(path: str | os.PathLike, *, rig: "str | os.PathLike | RigMap | None" = None, units: str | None = None,
               up: str | None = None, fps: float = 30.0, smoothing: str = "none") -> tuple[np.ndarray, dict]:
    """(T, 133, 3) participant-frame keypoints at ``fps`` from a BVH file, and what the import did (for meta and report)."""
    clip = parse_bvh(path)
    source = clip.source
    rig_map, how = _rig_for(clip, rig)
    res = resolve(rig_map, clip.names, source)

    def joint_of(name: str) -> int:
        return res.keypoints[sk.WHOLEBODY_NAMES.index(name)]

    rest_native = forward_kinematics(clip, rest=True)[0][0]
    head = res.frames["head"]
    ankles_native = 0.5 * (rest_native[joint_of("left_ankle")] + rest_native[joint_of("right_ankle")])
    up_how = "given (--up)" if up else "guessed: the longer of the y and z extents, head above the ankles"
    up = up or guess_up(rest_native, rest_native[head], ankles_native)
    if up not in UP_ROTATIONS:
        raise MotionImportError(f"{source}: field 'up': {up!r} is not one of {', '.join(UP_ROTATIONS)}")
    turn = UP_ROTATIONS[up]
    rest_z = rest_native @ turn.T
    extent = float(np.ptp(rest_z[:, 2]))
    units_how = "given (--units)" if units else f"guessed from the rest skeleton's height ({extent:g} file units)"
    units = units or guess_units(extent, source)
    if units not in UNIT_SCALES:
        raise MotionImportError(f"{source}: field 'units': {units!r} is not one of {', '.join(UNIT_SCALES)}")
    scale = UNIT_SCALES[units]
    rest = rest_z * scale

    def rest_left(points: np.ndarray) -> np.ndarray:
        return ((points[joint_of("left_hip")] - points[joint_of("right_hip")]
                 + points[joint_of("left_shoulder")] - points[joint_of("right_shoulder")]) * np.array([1.0, 1.0, 0.0]))

    mirrored, check = _mirror_check(rest, rest_left(rest), res, joint_of)
    if mirrored:   # a left-handed source: reflect it once, before any template is placed
        turn = MIRROR_X @ turn
        rest = rest @ MIRROR_X.T
    left_rest = rest_left(rest)
    axes_rest = body_axes(left_rest)
    positions, rotations = forward_kinematics(clip)
    positions = (positions @ turn.T) * scale
    rotations = np.einsum("ij,tkjl,ml->tkim", turn, rotations, turn)
    floor_rest = float(rest[:, 2].min())
    stature = float((rest[head, 2] - floor_rest) / HEAD_PIVOT_FRACTION)

    out = np.full((clip.num_frames, sk.NUM_WHOLEBODY, 3), np.nan)
    for index, joint in res.keypoints.items():
        out[:, index] = positions[:, joint]

    def carry(frame_joint: int, rest_points: np.ndarray) -> np.ndarray:
        """(T, K, 3): rest-pose points carried rigidly by a joint (its global rotation is the identity at rest)."""
        return positions[:, frame_joint, None] + np.einsum("tij,kj->tki", rotations[:, frame_joint],
                                                           rest_points - rest[frame_joint])

    # Face, nose, eyes, ears: the head template in the head joint's frame (fitted to the rig's eyes if it has them).
    if "left_eye" in res.frames:
        eyes = [axes_rest.T @ (rest[res.frames[k]] - rest[head]) for k in ("left_eye", "right_eye")]
        head_local = face_points_fitted(*eyes)
        face_how = f"template ({FACE_TEMPLATE}) fitted to the rig's eye joints, carried by joint {clip.names[head]!r}"
    else:
        head_local = face_points(stature / 1.75)
        face_how = f"template ({FACE_TEMPLATE}), carried by joint {clip.names[head]!r}"
    head_points = carry(head, rest[head] + head_local @ axes_rest.T)
    synthesized: list[int] = []
    for k, index in enumerate(list(range(5)) + list(range(sk.FACE.start, sk.FACE.stop))):
        if index not in res.keypoints:
            out[:, index] = head_points[:, k]
            synthesized.append(index)

    # Hands: mapped finger chains, or the relaxed template carried by the wrist (hand) joint.
    for side, offset in (("left", sk.LEFT_HAND_OFFSET), ("right", sk.RIGHT_HAND_OFFSET)):
        wrist_kp = sk.LEFT_WRIST if side == "left" else sk.RIGHT_WRIST
        if offset not in res.keypoints:
            out[:, offset] = out[:, wrist_kp]
        if res.hands[side] == "mapped":
            continue
        frame_joint = res.frames[f"{side}_hand"]
        along = rest[joint_of(f"{side}_wrist")] - rest[joint_of(f"{side}_elbow")]
        hand_rot = hand_axes(side, along, palm_hint(side, along, left_rest))
        rest_points = rest[joint_of(f"{side}_wrist")] + hand_local(stature)[1:] @ hand_rot.T
        out[:, offset + 1:offset + 21] = carry(frame_joint, rest_points)
        synthesized.extend(range(offset + 1, offset + 21))

    # Feet points the rig lacks: rigid on the ankle (foot) joint, the foot pointing along the rig's toe if it has one.
    for side, first in (("left", 17), ("right", 20)):
        missing = [first + k for k in range(3) if first + k not in res.keypoints]
        if not missing:
            continue
        ankle = rest[joint_of(f"{side}_ankle")]
        foot_axes = axes_rest
        if first in res.keypoints:
            toe = (rest[res.keypoints[first]] - ankle) * np.array([1.0, 1.0, 0.0])
            if np.linalg.norm(toe) > 1e-6:
                foot_axes = body_axes(np.cross(np.array([0.0, 0.0, 1.0]), toe))
        local = foot_local(side, stature, float(ankle[2] - floor_rest))
        points = carry(res.frames[f"{side}_foot"], ankle + local @ foot_axes.T)
        for k in missing:
            out[:, k] = points[:, k - first]
            synthesized.append(k)

    joints, placement = to_participant_frame(out, source)
    joints = smooth(joints, smoothing, clip.fps)
    joints = resample(joints, clip.fps, fps)
    hands = res.hands["left"] if res.hands["left"] == res.hands["right"] else dict(res.hands)
    info = {
        "source_format": "bvh", "rig": rig_map.name, "rig_file": rig_map.path, "rig_how": how,
        "units": units, "units_how": units_how, "up": up, "up_how": up_how, "mirrored_source": mirrored,
        "handedness_check": check, "source_fps": round(clip.fps, 6), "fps": float(fps),
        "frames_in": clip.num_frames, "frames_out": int(joints.shape[0]), "frames_dropped": [],
        "frames_interpolated": {}, "source_joints": len([j for j in clip.joints if not j.is_end_site]),
        "keypoints_mapped": len(res.keypoints), "keypoints_synthesized": [sk.WHOLEBODY_NAMES[k] for k in sorted(synthesized)],
        "missing_joints": res.unmapped, "hands": hands, "face": face_how,
        "hand_template": HAND_TEMPLATE, "foot_template": FOOT_TEMPLATE, "stature_m": round(stature, 3),
        "smoothing": smoothing, "smoothing_params": SMOOTHER_PARAMS[smoothing], **placement,
    }
    return joints, info


def _mirror_check(rest: np.ndarray, left: np.ndarray, res: ResolvedRig, joint_of) -> tuple[bool, str]:
    """Whether the rest pose is a mirror image (toes behind the ankles when forward = left x up)."""
    forward = body_axes(left)[:, 0]
    votes = []
    for side, first in (("left", 17), ("right", 20)):
        if first in res.keypoints:
            votes.append(float(np.dot(rest[res.keypoints[first]] - rest[joint_of(f"{side}_ankle")], forward)))
    what = "the big toes"
    if not votes and "left_eye" in res.frames:
        eyes = 0.5 * (rest[res.frames["left_eye"]] + rest[res.frames["right_eye"]])
        votes.append(float(np.dot(eyes - rest[res.frames["head"]], forward)))
        what = "the eyes"
    if not votes:
        return False, "not checked: the rig maps no toe and no eye joints"
    mirrored = float(np.sum(votes)) < 0.0
    side = "behind" if mirrored else "in front of"
    return mirrored, f"{what} lie {side} the body when forward = left x up" + (": source mirrored, x reflected" if mirrored else "")
