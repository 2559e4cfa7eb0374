"""BVH import: the parser, forward kinematics, units, up axis, facing, rigs, hands and resampling."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sg.core import skeleton as sk
from sim.motion.importers import MotionImportError
from sim.motion.importers.bvh import BvhClip, BvhJoint, format_bvh, forward_kinematics, import_bvh, parse_bvh
from sim.motion.importers.frame import UP_ROTATIONS
from sim.motion.importers.rigs import RIGS_DIR, load_rig
from sim.motion.recording import bone_lengths

ROT = "Zrotation Xrotation Yrotation".split()
POS = "Xposition Yposition Zposition".split()

# A CMU-style skeleton, Y-up, centimetres, facing +Z with the person's left at +X, T-pose at rest.
CMU = [
    ("Hips", None, (0, 95, 0)),
    ("LHipJoint", "Hips", (4, 0, 0)), ("LeftUpLeg", "LHipJoint", (5, -3, 0)), ("LeftLeg", "LeftUpLeg", (0, -44, 0)),
    ("LeftFoot", "LeftLeg", (0, -40, 0)), ("LeftToeBase", "LeftFoot", (0, -6, 12)), ("LeftToeBase/end", "LeftToeBase", (0, 0, 5)),
    ("RHipJoint", "Hips", (-4, 0, 0)), ("RightUpLeg", "RHipJoint", (-5, -3, 0)), ("RightLeg", "RightUpLeg", (0, -44, 0)),
    ("RightFoot", "RightLeg", (0, -40, 0)), ("RightToeBase", "RightFoot", (0, -6, 12)),
    ("RightToeBase/end", "RightToeBase", (0, 0, 5)),
    ("LowerBack", "Hips", (0, 10, 0)), ("Spine1", "LowerBack", (0, 20, 0)), ("Neck", "Spine1", (0, 18, 0)),
    ("Head", "Neck", (0, 10, 0)), ("Head/end", "Head", (0, 15, 0)),
    ("LeftShoulder", "Spine1", (4, 15, 0)), ("LeftArm", "LeftShoulder", (14, 0, 0)), ("LeftForeArm", "LeftArm", (28, 0, 0)),
    ("LeftHand", "LeftForeArm", (25, 0, 0)), ("LeftHand/end", "LeftHand", (18, 0, 0)),
    ("RightShoulder", "Spine1", (-4, 15, 0)), ("RightArm", "RightShoulder", (-14, 0, 0)),
    ("RightForeArm", "RightArm", (-28, 0, 0)), ("RightHand", "RightForeArm", (-25, 0, 0)),
    ("RightHand/end", "RightHand", (-18, 0, 0)),
]
UNITY_NAMES = {"LHipJoint": None, "RHipJoint": None, "LeftUpLeg": "LeftUpperLeg", "LeftLeg": "LeftLowerLeg",
               "RightUpLeg": "RightUpperLeg", "RightLeg": "RightLowerLeg", "LeftToeBase": "LeftToes",
               "RightToeBase": "RightToes", "LowerBack": "Spine", "Spine1": "Chest", "LeftArm": "LeftUpperArm",
               "LeftForeArm": "LeftLowerArm", "RightArm": "RightUpperArm", "RightForeArm": "RightLowerArm"}


def finger_rig() -> list:
    """CMU's body renamed to Unity Humanoid names, with eyes and five three-bone fingers per hand."""
    spec = []
    for name, parent, offset in CMU:
        if name.endswith("Hand/end"):
            continue
        if name in ("LHipJoint", "RHipJoint"):
            continue
        base, _, end = name.partition("/")
        new = UNITY_NAMES.get(base, base) + ("/end" if end else "")
        par = parent
        if parent in ("LHipJoint", "RHipJoint"):
            par, offset = "Hips", (9 if parent[0] == "L" else -9, -3, 0)
        spec.append((new, UNITY_NAMES.get(par, par) if par else None, offset))
    spec += [("LeftEye", "Head", (3.2, 6, 8)), ("RightEye", "Head", (-3.2, 6, 8))]
    for side, s in (("Left", 1), ("Right", -1)):
        for f, (finger, spread) in enumerate(zip(("Thumb", "Index", "Middle", "Ring", "Little"), (4, 2.5, 0.5, -1.5, -3.5))):
            parent = f"{side}Hand"
            base = (s * (2.5 if f == 0 else 9.0), -1.0 if f == 0 else 0.0, spread)
            lengths = (4.0, 3.0, 2.5) if f == 0 else (4.5, 2.8, 2.2)
            for k, seg in enumerate(("Proximal", "Intermediate", "Distal")):
                name = f"{side}{finger}{seg}"
                spec.append((name, parent, base if k == 0 else (s * lengths[k - 1], 0, 0)))
                parent = name
            spec.append((f"{parent}/end", parent, (s * lengths[2], 0, 0)))
    return spec


def make_clip(spec, frames: int = 1, fps: float = 120.0, rot_order=ROT, pos_order=POS, interleave=False) -> BvhClip:
    """A BvhClip of ``spec`` (name, parent, offset); the root has 6 channels, other joints 3, End Sites none."""
    names = [s[0] for s in spec]
    joints, column = [], 0
    for name, parent, offset in spec:
        if name.endswith("/end") or "/end" in name:
            channels = []
        elif parent is None:
            channels = ([c for pair in zip(pos_order, rot_order) for c in pair] if interleave
                        else list(pos_order) + list(rot_order))
        else:
            channels = list(rot_order)
        joints.append(BvhJoint(name=name, parent=-1 if parent is None else names.index(parent),
                               offset=np.array(offset, float), channels=channels, first_channel=column))
        column += len(channels)
    clip = BvhClip(source="<test>", joints=joints, frame_time=1.0 / fps, motion=np.zeros((frames, column)))
    set_root_position(clip, np.tile(spec[0][2], (frames, 1)))
    return clip


def channel_columns(clip: BvhClip, name: str, kind: str) -> list[int]:
    joint = clip.joints[clip.names.index(name)]
    return [joint.first_channel + joint.channels.index(f"{a}{kind}") for a in "XYZ"]


def set_root_position(clip: BvhClip, xyz: np.ndarray) -> None:
    clip.motion[:, channel_columns(clip, clip.joints[0].name, "position")] = xyz


def set_rotation(clip: BvhClip, name: str, rot: Rotation) -> None:
    """Write per-frame rotations into ``name``'s channels, in that joint's own channel order."""
    joint = clip.joints[clip.names.index(name)]
    axes = "".join(c[0] for c in joint.channels if c.endswith("rotation"))
    angles = np.atleast_2d(rot.as_euler(axes, degrees=True))
    for i, axis in enumerate(axes):
        clip.motion[:, joint.first_channel + joint.channels.index(f"{axis}rotation")] = angles[:, i]


def write(tmp_path, clip: BvhClip, name: str = "take.bvh"):
    path = tmp_path / name
    path.write_text(format_bvh(clip))
    return path


def posed_clip(spec=CMU, frames=3, **kw) -> BvhClip:
    """An asymmetric pose: left arm down and forward, right elbow bent, head turned, whole body turned 30 deg."""
    clip = make_clip(spec, frames=frames, **kw)
    names = clip.names
    t = np.linspace(0, 1, frames)[:, None]
    arm = "LeftArm" if "LeftArm" in names else "LeftUpperArm"
    fore = "RightForeArm" if "RightForeArm" in names else "RightLowerArm"
    set_rotation(clip, arm, Rotation.from_euler("ZY", np.hstack([-70 + 0 * t, -30 * t]), degrees=True))
    set_rotation(clip, fore, Rotation.from_euler("Y", 80 * t + 10, degrees=True))
    set_rotation(clip, "Head", Rotation.from_euler("Y", 25 * t, degrees=True))
    set_rotation(clip, "LeftHand", Rotation.from_euler("X", 40 * t, degrees=True))
    set_rotation(clip, names[0], Rotation.from_euler("Y", np.full((frames, 1), 30.0), degrees=True))
    set_root_position(clip, np.array([10.0, 95.0, -20.0]) + t * np.array([5.0, 0.0, 3.0]))
    return clip


def _matrix(axis: str, degrees: float) -> np.ndarray:
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    return {"X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def reference_fk(clip: BvhClip, frame: int) -> np.ndarray:
    """Independent FK for one frame: explicit axis matrices multiplied in channel order."""
    pos, rot = {}, {}
    for k, joint in enumerate(clip.joints):
        values = clip.motion[frame, joint.first_channel:joint.first_channel + len(joint.channels)]
        local = np.eye(3)
        translation = joint.offset.copy()
        for channel, value in zip(joint.channels, values):
            if channel.endswith("rotation"):
                local = local @ _matrix(channel[0], value)
            else:
                translation["XYZ".index(channel[0])] = value
        if joint.parent < 0:
            pos[k], rot[k] = translation, local
        else:
            pos[k] = pos[joint.parent] + rot[joint.parent] @ translation
            rot[k] = rot[joint.parent] @ local
    return np.array([pos[k] for k in range(len(clip.joints))])


def test_fk_recovers_known_joint_positions_of_a_known_pose(tmp_path):
    clip = make_clip(CMU)
    set_rotation(clip, "LeftArm", Rotation.from_euler("Z", [[-90.0]], degrees=True))   # left arm straight down
    set_root_position(clip, np.array([[12.0, 95.0, -7.0]]))
    parsed = parse_bvh(write(tmp_path, clip))
    positions, _ = forward_kinematics(parsed)
    at = {n: positions[0, i] for i, n in enumerate(parsed.names)}
    shoulder = np.array([12.0 + 4 + 14, 95 + 10 + 20 + 15, -7.0])
    np.testing.assert_allclose(at["LeftArm"], shoulder, atol=1e-4)
    np.testing.assert_allclose(at["LeftForeArm"], shoulder + [0, -28, 0], atol=1e-4)
    np.testing.assert_allclose(at["LeftHand"], shoulder + [0, -53, 0], atol=1e-4)
    np.testing.assert_allclose(at["LeftToeBase/end"], [12 + 9, 95 - 3 - 44 - 40 - 6, -7 + 17], atol=1e-4)
    # A random pose against independent FK: within 1 mm (file units are cm).
    clip = posed_clip(frames=2)
    rng = np.random.default_rng(0)
    for joint in clip.joints[1:]:
        if joint.channels:
            set_rotation(clip, joint.name, Rotation.from_euler("ZXY", rng.uniform(-60, 60, (2, 3)), degrees=True))
    parsed = parse_bvh(write(tmp_path, clip))
    positions, _ = forward_kinematics(parsed)
    assert np.abs(positions[1] - reference_fk(clip, 1)).max() < 0.1


@pytest.mark.parametrize("rot_order,pos_order,interleave", [
    ("Xrotation Yrotation Zrotation", "Xposition Yposition Zposition", False),
    ("Yrotation Zrotation Xrotation", "Zposition Xposition Yposition", False),
    ("Zrotation Yrotation Xrotation", "Yposition Zposition Xposition", True),
])
def test_channel_order_permutations_give_the_same_positions(tmp_path, rot_order, pos_order, interleave):
    rng = np.random.default_rng(1)
    rotations = {j[0]: Rotation.from_euler("XYZ", rng.uniform(-50, 50, (4, 3)), degrees=True) for j in CMU}

    def build(rot, pos, inter):
        clip = make_clip(CMU, frames=4, rot_order=rot.split(), pos_order=pos.split(), interleave=inter)
        for joint in clip.joints:
            if joint.channels:
                set_rotation(clip, joint.name, rotations[joint.name])
        set_root_position(clip, np.array([[3.0, 95.0, 1.0]] * 4) + np.arange(4)[:, None])
        return forward_kinematics(parse_bvh(write(tmp_path, clip, f"{rot[0]}{pos[0]}{inter}.bvh")))

    base_pos, base_rot = build("Zrotation Xrotation Yrotation", "Xposition Yposition Zposition", False)
    pos, rot = build(rot_order, pos_order, interleave)
    np.testing.assert_allclose(pos, base_pos, atol=1e-4)
    np.testing.assert_allclose(rot, base_rot, atol=1e-6)


def _to_z_up_metres(clip: BvhClip, scale: float) -> BvhClip:
    """The same motion written Z-up in another unit: offsets and root positions turned and scaled, rotations conjugated."""
    turn = UP_ROTATIONS["y"]
    out = make_clip([(j.name, None if j.parent < 0 else clip.joints[j.parent].name, tuple(turn @ j.offset * scale))
                     for j in clip.joints], frames=clip.num_frames, fps=clip.fps)
    positions, rotations = forward_kinematics(clip)
    for k, joint in enumerate(clip.joints):
        if not joint.channels:
            continue
        parent_rot = rotations[:, joint.parent] if joint.parent >= 0 else np.eye(3)
        local = np.swapaxes(parent_rot, -1, -2) @ rotations[:, k] if joint.parent >= 0 else rotations[:, k]
        set_rotation(out, joint.name, Rotation.from_matrix(turn @ local @ turn.T))
    set_root_position(out, positions[:, 0] @ turn.T * scale)
    return out


def test_a_z_up_metre_file_equals_a_y_up_centimetre_file(tmp_path):
    clip = posed_clip(frames=4)
    cm_joints, cm_info = import_bvh(write(tmp_path, clip, "ycm.bvh"))
    m_joints, m_info = import_bvh(write(tmp_path, _to_z_up_metres(clip, 0.01), "zm.bvh"))
    assert (cm_info["units"], cm_info["up"]) == ("cm", "y") and (m_info["units"], m_info["up"]) == ("m", "z")
    assert np.abs(cm_joints - m_joints).max() < 1e-3
    inch_joints, inch_info = import_bvh(write(tmp_path, _to_z_up_metres(clip, 1 / 2.54), "zin.bvh"))
    assert inch_info["units"] == "inch" and np.abs(inch_joints - cm_joints).max() < 1e-3


def test_the_participant_frame_faces_x_with_left_at_plus_y_on_the_floor(tmp_path):
    joints, info = import_bvh(write(tmp_path, posed_clip(frames=3)))
    assert joints.shape == (1, 133, 3) or joints.shape[1:] == (133, 3)
    first = joints[0]
    assert first[sk.LEFT_HIP, 1] > 0.05 and first[sk.RIGHT_HIP, 1] < -0.05          # left is +y
    assert abs(first[sk.LEFT_HIP, 0] - first[sk.RIGHT_HIP, 0]) < 1e-6              # hips square to x
    assert first[0, 0] > first[3, 0] + 0.05                                         # nose ahead of the ears
    assert first[17, 0] > first[15, 0] + 0.1                                        # toes ahead of the ankle
    np.testing.assert_allclose(0.5 * (first[15, :2] + first[16, :2]), [0, 0], atol=1e-9)
    assert abs(joints[:, 17:23, 2].min()) < 1e-9                                    # floor at z = 0
    assert 1.6 < info["stature_m"] < 1.9 and info["mirrored_source"] is False


def test_a_turned_and_a_mirrored_source_give_the_same_person(tmp_path):
    clip = posed_clip(frames=3)
    base, _ = import_bvh(write(tmp_path, clip, "base.bvh"))
    turned = posed_clip(frames=3)
    hips = Rotation.from_euler("Y", np.full((3, 1), 30.0 + 180.0), degrees=True)
    set_rotation(turned, "Hips", hips)
    set_root_position(turned, -forward_kinematics(clip)[0][:, 0] * [1, -1, 1])
    turned_joints, _ = import_bvh(write(tmp_path, turned, "turned.bvh"))
    assert np.abs(turned_joints - base).max() < 1e-3
    # A left-handed source (x negated): reflected once, left stays left.
    flip = np.diag([-1.0, 1.0, 1.0])
    mirror = make_clip([(j.name, None if j.parent < 0 else clip.joints[j.parent].name, tuple(flip @ j.offset))
                        for j in clip.joints], frames=3)
    positions, rotations = forward_kinematics(clip)
    for k, joint in enumerate(clip.joints):
        if joint.channels:
            local = rotations[:, k] if joint.parent < 0 else np.swapaxes(rotations[:, joint.parent], -1, -2) @ rotations[:, k]
            set_rotation(mirror, joint.name, Rotation.from_matrix(flip @ local @ flip))
    set_root_position(mirror, positions[:, 0] @ flip)
    mirrored_joints, info = import_bvh(write(tmp_path, mirror, "mirror.bvh"))
    assert info["mirrored_source"] is True
    assert np.abs(mirrored_joints - base).max() < 1e-3


def test_a_rig_without_fingers_gets_rigid_relaxed_hands_that_turn_with_the_wrist(tmp_path):
    joints, info = import_bvh(write(tmp_path, posed_clip(frames=5)))
    assert info["hands"] == "posed-from-wrist" and info["rig"] == "cmu"
    assert "left_hand_index4" in info["keypoints_synthesized"]
    hand = [(sk.LEFT_HAND_OFFSET + p, sk.LEFT_HAND_OFFSET + j) for j, p in enumerate(sk.HAND21_PARENTS) if p >= 0]
    lengths = bone_lengths(joints, tuple(hand))
    assert np.ptp(lengths, axis=0).max() < 1e-6                                     # rigid: no finger motion
    np.testing.assert_allclose(joints[:, sk.LEFT_HAND_OFFSET], joints[:, sk.LEFT_WRIST])
    # The left hand's roll (0 -> 40 deg) turns the template about the forearm: the thumb tip moves.
    tip = joints[:, sk.LEFT_HAND_OFFSET + 4] - joints[:, sk.LEFT_WRIST]
    assert np.linalg.norm(tip[-1] - tip[0]) > 0.01
    face = joints[:, sk.FACE]
    head_span = np.linalg.norm(face[:, 0] - face[:, 16], axis=1)
    assert np.ptp(head_span) < 1e-6                                                 # the face is rigid too


def test_a_full_finger_rig_maps_every_finger_joint_and_fits_the_face_to_the_eyes(tmp_path):
    spec = finger_rig()
    clip = posed_clip(spec, frames=3, fps=30.0)
    path = write(tmp_path, clip)
    joints, info = import_bvh(path)
    assert info["rig"] == "finger_rig" and info["hands"] == "mapped"
    assert not any(n.startswith(("left_hand", "right_hand")) for n in info["keypoints_synthesized"])
    # The mapped tip and eyes sit where the FK puts the rig's own joints (compare distances: frame-free).
    parsed = parse_bvh(path)
    positions, _ = forward_kinematics(parsed)
    # The written file holds the in-memory clip (its joint list is not in depth-first order).
    by_name = [parsed.names.index(n) for n in clip.names]
    np.testing.assert_allclose(positions[:, by_name], forward_kinematics(clip)[0], atol=1e-4)
    at = lambda n: positions[:, parsed.names.index(n)] * 0.01   # noqa: E731
    tip = np.linalg.norm(at("LeftIndexDistal/end") - at("LeftHand"), axis=1)
    np.testing.assert_allclose(np.linalg.norm(joints[:, sk.LEFT_HAND_OFFSET + 8] - joints[:, sk.LEFT_WRIST], axis=1), tip, atol=1e-4)
    eyes = np.linalg.norm(at("LeftEye") - at("RightEye"), axis=1)
    np.testing.assert_allclose(np.linalg.norm(joints[:, 1] - joints[:, 2], axis=1), eyes, atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(joints[:, 1] - joints[:, sk.LEFT_WRIST], axis=1),
                               np.linalg.norm(at("LeftEye") - at("LeftHand"), axis=1), atol=1e-4)


def test_120_fps_is_resampled_to_30_fps(tmp_path):
    clip = posed_clip(frames=121)
    joints_120, info_120 = import_bvh(write(tmp_path, clip), fps=120.0)
    joints_30, info = import_bvh(write(tmp_path, clip), fps=30.0)
    assert info["source_fps"] == 120.0 and info["frames_in"] == 121 and joints_30.shape[0] == 31
    np.testing.assert_allclose(joints_30, joints_120[::4], atol=1e-9)
    joints_24, _ = import_bvh(write(tmp_path, clip), fps=24.0)                  # 5 source frames per output frame
    np.testing.assert_allclose(joints_24[1], joints_120[5], atol=1e-9)
    joints_50, _ = import_bvh(write(tmp_path, clip), fps=50.0)                  # 2.4 frames: interpolated
    np.testing.assert_allclose(joints_50[1], 0.6 * joints_120[2] + 0.4 * joints_120[3], atol=1e-9)


def test_rig_detection_strips_a_namespace_and_names_the_missing_joint(tmp_path):
    mixamo = [("mixamorig:" + n.replace("LowerBack", "Spine").replace("Spine1", "Spine2") if "/" not in n
               else "mixamorig:" + n, None if p is None else "mixamorig:" + p.replace("LowerBack", "Spine").replace("Spine1", "Spine2"), o)
              for n, p, o in CMU if n not in ("LHipJoint", "RHipJoint")]
    mixamo = [(n, "mixamorig:Hips" if p in ("mixamorig:LHipJoint", "mixamorig:RHipJoint") else p, o) for n, p, o in mixamo]
    _, info = import_bvh(write(tmp_path, make_clip(mixamo), "mixamo.bvh"))
    assert info["rig"] == "mixamo" and info["hands"] == "posed-from-wrist"
    unknown = [(n.replace("Left", "L_").replace("Right", "R_"), p and p.replace("Left", "L_").replace("Right", "R_"), o)
               for n, p, o in CMU]
    with pytest.raises(MotionImportError, match=r"odd\.bvh: no joint-map preset fits.*cmu: no joint 'LeftArm'"):
        import_bvh(write(tmp_path, make_clip(unknown), "odd.bvh"))
    with pytest.raises(MotionImportError, match=r"odd\.bvh: rig 'cmu' \(.*cmu\.toml\): joint 'LeftArm' for left_shoulder"):
        import_bvh(tmp_path / "odd.bvh", rig=RIGS_DIR / "cmu.toml")


def test_bad_bvh_files_are_refused_naming_file_and_line(tmp_path):
    text = format_bvh(make_clip(CMU, frames=2))
    lines = text.splitlines()
    bad = tmp_path / "short.bvh"
    bad.write_text("\n".join(lines[:-1] + [" ".join(lines[-1].split()[:-1])]) + "\n")
    with pytest.raises(MotionImportError, match=rf"short\.bvh: line {len(lines)}: frame 1: expected 72 channel values"):
        parse_bvh(bad)
    bad.write_text(text.replace("CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 3 Zrotation Xrotation Wrotation", 1))
    with pytest.raises(MotionImportError, match=r"short\.bvh: line \d+: CHANNELS of LHipJoint"):
        parse_bvh(bad)
    bad.write_text(text.replace("Frames: 2", "Frames: 3"))
    with pytest.raises(MotionImportError, match=r"line \d+: Frames: says 3, the file has 2"):
        parse_bvh(bad)
    bad.write_text(text.replace("HIERARCHY", "HIERARCHIE"))
    with pytest.raises(MotionImportError, match=r"line 1: not a BVH file"):
        parse_bvh(bad)
    tiny = [(n, p, tuple(np.array(o) * 0.001)) for n, p, o in CMU]
    with pytest.raises(MotionImportError, match=r"tiny\.bvh: field 'units'.*pass --units"):
        import_bvh(write(tmp_path, make_clip(tiny), "tiny.bvh"))


def test_the_makehuman_preset_names_joints_of_the_makehuman_default_rig():
    import json
    from pathlib import Path

    mhskel = Path(__file__).resolve().parents[4] / "shared" / "assets" / "makehuman" / "default.mhskel"
    if not mhskel.exists():
        pytest.skip(f"{mhskel} not in this checkout")
    bones = set(json.loads(mhskel.read_text())["bones"])
    rig = load_rig(RIGS_DIR / "makehuman_default.toml")
    for candidates in list(rig.keypoints.values()) + list(rig.frames.values()):
        assert any(c.split("/")[0] in bones for c in candidates), candidates


def _makehuman_asset():
    from pathlib import Path

    asset = Path(__file__).resolve().parents[4] / "shared" / "assets" / "makehuman"
    if not (asset / "default.mhskel").exists() or not (asset / "base.obj").exists():
        pytest.skip(f"{asset} not in this checkout")
    return asset


def makehuman_clip(asset, frames: int = 3) -> BvhClip:
    """A BVH of MakeHuman's default rig at its rest pose: one joint per bone at the bone's head, leaf tails as End Sites."""
    import json

    verts = np.array([[float(x) for x in line.split()[1:4]]
                      for line in (asset / "base.obj").read_text().splitlines() if line.startswith("v ")])
    skel = json.loads((asset / "default.mhskel").read_text())
    bones = skel["bones"]
    where = lambda ref: verts[skel["joints"][ref]].mean(0)   # noqa: E731
    children = {b: sorted(c for c, v in bones.items() if v["parent"] == b) for b in bones}
    joints, index, column = [], {}, 0

    def visit(name: str) -> None:
        nonlocal column
        bone, parent = bones[name], bones[name]["parent"]
        head = where(bone["head"])
        channels = (POS if parent is None else []) + ROT
        index[name] = len(joints)
        joints.append(BvhJoint(name=name, parent=index[parent] if parent else -1,
                               offset=head - (where(bones[parent]["head"]) if parent else 0.0),
                               channels=list(channels), first_channel=column))
        column += len(channels)
        if not children[name]:
            joints.append(BvhJoint(name=name + "/end", parent=index[name], offset=where(bone["tail"]) - head))
        for child in children[name]:
            visit(child)

    for root in sorted(b for b, v in bones.items() if v["parent"] is None):
        visit(root)
    clip = BvhClip(source="<makehuman>", joints=joints, frame_time=1 / 30, motion=np.zeros((frames, column)))
    clip.motion[:, :3] = joints[0].offset
    return clip


def test_a_bvh_of_the_makehuman_default_rig_imports_with_its_preset(tmp_path):
    clip = makehuman_clip(_makehuman_asset())
    set_rotation(clip, "upperarm01.R", Rotation.from_euler("X", np.linspace(0, 60, 3)[:, None], degrees=True))
    joints, info = import_bvh(write(tmp_path, clip, "mh.bvh"))
    assert (info["rig"], info["units"], info["up"], info["hands"]) == ("makehuman_default", "dm", "y", "mapped")
    assert info["mirrored_source"] is False and 1.6 < info["stature_m"] < 1.85
    assert "fitted to the rig's eye joints" in info["face"]
    first = joints[0]
    assert first[sk.LEFT_WRIST, 1] > 0.3 and first[sk.RIGHT_WRIST, 1] < -0.3     # left stays left
    assert first[sk.LEFT_HAND_OFFSET + 4, 0] > first[sk.LEFT_WRIST, 0]           # thumb tip ahead of the wrist
    assert first[0, 0] > first[3, 0]                                            # nose ahead of the ears
    rec_joints = joints.astype(np.float32)
    from sim.motion.importers.assemble import make_recording
    from sim.motion.recording import validate_recording

    validate_recording(make_recording(rec_joints, 30.0, "wave", "mh", {}, None, "mh.bvh"))
