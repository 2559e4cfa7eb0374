"""Avatars: a human body with volume, built from mocap bodies and driven by a recording.

Each avatar is ~50 mocap bodies (capsules per bone including 16 finger bones per hand, a torso
box, a head ellipsoid with hair, palms, feet and an optional phone). Sizes come from the
recording's median bone lengths, colours from ``meta["appearance"]``. The world writes the
mocap poses every frame from the avatar's 133 keypoints in the world frame.

With ``WorldConfig(avatar="mesh")`` the same bodies also carry a skinned MakeHuman mesh
(``sim.humans``): the camera sees the mesh, while the capsules, drawn at ``GHOST_ALPHA``, stay the
bodies that rays and contacts meet.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from sg.core import skeleton as sk

AVATAR_CONTYPE, AVATAR_CONAFFINITY = 4, 2   # collide with the robot's collision geoms only
AVATAR_GROUP = 1
PARK_POS = np.array([0.0, 0.0, -20.0])      # unused avatars wait below the floor
GHOST_ALPHA = 1e-4                          # capsules under a skinned mesh: drawn, but no visible colour

# (name, keypoint a, keypoint b, radius at 1.75 m stature, appearance part). -1/-2 are virtual points.
_MID_SHOULDER, _HEAD_CENTRE, _L_TOES, _R_TOES = -1, -2, -3, -4
_HEAD_LIFT = np.array([0.0, 0.0, 0.02])  # head centre above the ear midpoint
_BONES: tuple[tuple[str, int, int, float, str], ...] = (
    ("l_upper_arm", sk.LEFT_SHOULDER, sk.LEFT_ELBOW, 0.045, "shirt"),
    ("r_upper_arm", sk.RIGHT_SHOULDER, sk.RIGHT_ELBOW, 0.045, "shirt"),
    ("l_forearm", sk.LEFT_ELBOW, sk.LEFT_WRIST, 0.035, "skin"),
    ("r_forearm", sk.RIGHT_ELBOW, sk.RIGHT_WRIST, 0.035, "skin"),
    ("l_thigh", sk.LEFT_HIP, 13, 0.07, "trousers"),
    ("r_thigh", sk.RIGHT_HIP, 14, 0.07, "trousers"),
    ("l_shin", 13, 15, 0.05, "trousers"),
    ("r_shin", 14, 16, 0.05, "trousers"),
    ("l_foot", 15, _L_TOES, 0.04, "shoes"),
    ("r_foot", 16, _R_TOES, 0.04, "shoes"),
    ("shoulders", sk.LEFT_SHOULDER, sk.RIGHT_SHOULDER, 0.055, "shirt"),
    ("hips", sk.LEFT_HIP, sk.RIGHT_HIP, 0.085, "trousers"),
    ("neck", _MID_SHOULDER, _HEAD_CENTRE, 0.045, "skin"),
)
_FINGER_RADIUS = 0.0085
_FINGER_BONES = tuple((j, p) for j, p in enumerate(sk.HAND21_PARENTS) if p >= 0 and j not in (5, 9, 13, 17))
_HAND_BASES = (5, 9, 13, 17)


def finger_bone_index(j: int, p: int) -> int:
    """Index k of the finger capsule ``{side}_finger{k}`` that spans COCO hand points p -> j."""
    return _FINGER_BONES.index((j, p))

# Visibility tolerance per keypoint: a ray may stop this far before the keypoint and still count
# as seeing it (the keypoint sits inside its own limb); roughly the local limb half-thickness.
KEYPOINT_TOLERANCE = np.full(sk.NUM_WHOLEBODY, 0.03)
KEYPOINT_TOLERANCE[[0, 1, 2]] = 0.03
KEYPOINT_TOLERANCE[[3, 4]] = 0.07
KEYPOINT_TOLERANCE[[5, 6]] = 0.085
KEYPOINT_TOLERANCE[[7, 8]] = 0.065
KEYPOINT_TOLERANCE[[9, 10]] = 0.055
KEYPOINT_TOLERANCE[[11, 12]] = 0.17
KEYPOINT_TOLERANCE[[13, 14]] = 0.08
KEYPOINT_TOLERANCE[[15, 16]] = 0.06
KEYPOINT_TOLERANCE[sk.FEET] = 0.05
KEYPOINT_TOLERANCE[sk.FACE] = 0.03
for _off in (sk.LEFT_HAND_OFFSET, sk.RIGHT_HAND_OFFSET):
    KEYPOINT_TOLERANCE[_off] = 0.05
    KEYPOINT_TOLERANCE[_off + 1: _off + 21] = 0.028

_DEFAULT_APPEARANCE = {"skin": [0.80, 0.62, 0.50], "shirt": [0.25, 0.40, 0.65], "trousers": [0.20, 0.20, 0.25],
                       "hair": [0.15, 0.10, 0.08]}


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n,3) arrays (np.cross is slow for tiny inputs)."""
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.sqrt(np.einsum("ij,ij->i", v, v)), 1e-9)[:, None]


def _quat_z_to(v: np.ndarray) -> np.ndarray:
    """(n,4) MuJoCo (w, x, y, z) quaternions of the shortest rotation taking +z onto each row of v (n,3)."""
    n = _unit(v)
    axis = np.stack([-n[:, 1], n[:, 0], np.zeros(len(n))], axis=1)           # z x n
    sin = np.linalg.norm(axis, axis=1)
    angle = np.arctan2(sin, n[:, 2])
    axis = np.where(sin[:, None] > 1e-9, axis / np.maximum(sin, 1e-12)[:, None], (1.0, 0.0, 0.0))  # v == +-z
    return Rotation.from_rotvec(axis * angle[:, None]).as_quat(scalar_first=True)


def _quat_from_axes(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(n,4) MuJoCo (w, x, y, z) quaternions of frames whose x and y axes are the (orthonormalised) rows of x, y."""
    x = _unit(x)
    y = _unit(y - x * np.einsum("ij,ij->i", x, y)[:, None])
    return Rotation.from_matrix(np.stack([x, y, _cross(x, y)], axis=2)).as_quat(scalar_first=True)


@dataclass
class AvatarShape:
    """Sizes and colours of one avatar, from a recording."""

    bone_half: dict[str, float]
    scale: float
    torso_half: tuple[float, float, float]
    head_half: tuple[float, float, float]
    finger_half: np.ndarray          # (2, 16) half-lengths
    palm_half: np.ndarray            # (2, 3)
    colours: dict[str, list[float]] = field(default_factory=dict)
    face_offsets: np.ndarray | None = None   # (3,3) nose, left ear, right ear minus the head centre (median)

    @staticmethod
    def from_recording(joints: np.ndarray, meta: dict) -> "AvatarShape":
        """Measure median bone lengths of (T,133,3) keypoints; take colours from meta['appearance']."""
        stature = float(meta.get("stature_m", 1.75))
        scale = stature / 1.75
        virt = _virtual_points(joints)

        def point(k: int) -> np.ndarray:
            return joints[:, k] if k >= 0 else virt[k]

        half = {name: 0.5 * float(np.median(np.linalg.norm(point(b) - point(a), axis=1)))
                for name, a, b, _, _ in _BONES}
        mid_sh = joints[:, [5, 6]].mean(1)
        mid_hip = joints[:, [11, 12]].mean(1)
        torso_len = float(np.median(np.linalg.norm(mid_sh - mid_hip, axis=1)))
        sh_w = float(np.median(np.linalg.norm(joints[:, 5] - joints[:, 6], axis=1)))
        ear_w = float(np.median(np.linalg.norm(joints[:, 3] - joints[:, 4], axis=1)))
        nose_depth = float(np.median(np.linalg.norm(joints[:, 0] - joints[:, [3, 4]].mean(1), axis=1)))
        fingers = np.zeros((2, len(_FINGER_BONES)))
        palms = np.zeros((2, 3))
        for h, off in enumerate((sk.LEFT_HAND_OFFSET, sk.RIGHT_HAND_OFFSET)):
            for k, (j, p) in enumerate(_FINGER_BONES):
                fingers[h, k] = 0.5 * float(np.median(np.linalg.norm(joints[:, off + j] - joints[:, off + p], axis=1)))
            length = float(np.median(np.linalg.norm(joints[:, off + 9] - joints[:, off], axis=1)))
            width = float(np.median(np.linalg.norm(joints[:, off + 5] - joints[:, off + 17], axis=1)))
            palms[h] = (0.5 * length, 0.5 * width + 0.008 * scale, 0.014 * scale)
        head_c = joints[:, [3, 4]].mean(1, keepdims=True) + _HEAD_LIFT
        face_offsets = np.median(joints[:, [0, 3, 4]] - head_c, axis=0)
        appearance = {**_DEFAULT_APPEARANCE, **meta.get("appearance", {})}
        colours = {k: list(map(float, v)) + [1.0] for k, v in appearance.items()}
        colours["shoes"] = [0.12, 0.10, 0.09, 1.0]
        return AvatarShape(
            bone_half=half, scale=scale,
            torso_half=(0.11 * scale, 0.5 * sh_w - 0.01 * scale, 0.5 * torso_len),
            head_half=(max(0.085 * scale, 0.9 * nose_depth), 0.5 * ear_w + 0.01 * scale, 0.115 * scale),
            finger_half=fingers, palm_half=palms, colours=colours, face_offsets=face_offsets,
        )


def _virtual_points(joints: np.ndarray) -> dict[int, np.ndarray]:
    head = joints[:, [3, 4]].mean(1) + _HEAD_LIFT
    return {
        _MID_SHOULDER: joints[:, [5, 6]].mean(1),
        _HEAD_CENTRE: head,
        _L_TOES: joints[:, [17, 18]].mean(1),
        _R_TOES: joints[:, [20, 21]].mean(1),
    }


class AvatarGeoms:
    """The mocap bodies of one avatar slot in a model, and how to pose and resize them."""

    BODY_NAMES = ([b[0] for b in _BONES] + ["torso", "head", "hair", "l_palm", "r_palm", "phone"]
                  + [f"{side}_finger{k}" for side in "lr" for k in range(len(_FINGER_BONES))])

    def __init__(self, prefix: str, twist: bool = False):
        self.prefix = prefix
        # Capsules are round, so their twist about the bone is free; a skinned mesh bound to them needs it
        # stable (shortest-arc frames flip for bones near -z, the legs), so mesh avatars ask for twist frames.
        self.twist = twist
        self.skin = None   # sim.humans.skin.HumanSkin in mesh mode: the camera sees it, the capsules go see-through

    @classmethod
    def add_to_spec(cls, spec: mujoco.MjSpec, prefix: str, twist: bool = False) -> "AvatarGeoms":
        """Add one avatar slot (mocap bodies with placeholder sizes) to ``spec``."""
        for name in cls.BODY_NAMES:
            body = spec.worldbody.add_body(name=f"{prefix}{name}", mocap=True, pos=PARK_POS)
            kind, size = mujoco.mjtGeom.mjGEOM_CAPSULE, [0.03, 0.1, 0]
            if name == "torso":
                kind, size = mujoco.mjtGeom.mjGEOM_BOX, [0.15, 0.1, 0.25]
            elif name in ("head", "hair"):
                kind, size = mujoco.mjtGeom.mjGEOM_ELLIPSOID, [0.09, 0.08, 0.11]
            elif name.endswith("palm"):
                kind, size = mujoco.mjtGeom.mjGEOM_BOX, [0.045, 0.04, 0.014]
            elif name == "phone":
                kind, size = mujoco.mjtGeom.mjGEOM_BOX, [0.075, 0.036, 0.005]
            body.add_geom(name=f"{prefix}{name}", type=kind, size=size, contype=AVATAR_CONTYPE,
                          conaffinity=AVATAR_CONAFFINITY, group=AVATAR_GROUP, rgba=[0.5, 0.5, 0.5, 1])
        return cls(prefix, twist)

    def bind(self, model: mujoco.MjModel) -> None:
        """Resolve body/geom names to ids once."""
        bodies = [model.body(f"{self.prefix}{n}").id for n in self.BODY_NAMES]
        self.mocap_ids = model.body_mocapid[bodies].copy()
        self.geom_ids = np.array([model.geom(f"{self.prefix}{n}").id for n in self.BODY_NAMES])
        self.index = {n: k for k, n in enumerate(self.BODY_NAMES)}
        self.shape: AvatarShape | None = None
        self.phone_hand: int | None = None
        if self.skin is not None:
            self.skin.bind(model)

    def apply_shape(self, model: mujoco.MjModel, shape: AvatarShape, phone_hand: int | None) -> None:
        """Resize and recolour this slot's geoms for one participant (no recompile)."""
        self.shape, self.phone_hand = shape, phone_hand
        s = shape.scale
        c = shape.colours

        def set_geom(name: str, size, rgba) -> None:
            g = self.geom_ids[self.index[name]]
            model.geom_size[g] = np.asarray(list(size) + [0.0] * (3 - len(size)))
            model.geom_rgba[g] = rgba
            model.geom_rbound[g] = float(np.linalg.norm(model.geom_size[g])) + model.geom_size[g][0]

        for name, _, _, radius, part in _BONES:
            set_geom(name, (radius * s, max(shape.bone_half[name], 1e-3)), c[part])
        set_geom("torso", shape.torso_half, c["shirt"])
        set_geom("head", shape.head_half, c["skin"])
        hx, hy, hz = shape.head_half
        set_geom("hair", (0.92 * hx, 1.03 * hy, 0.85 * hz), c["hair"])
        for h, side in enumerate("lr"):
            set_geom(f"{side}_palm", shape.palm_half[h], c["skin"])
            for k in range(len(_FINGER_BONES)):
                set_geom(f"{side}_finger{k}", (_FINGER_RADIUS * s, max(shape.finger_half[h, k], 1e-3)), c["skin"])
        set_geom("phone", (0.072, 0.035, 0.0045), [0.05, 0.05, 0.06, 1.0])
        if self.skin is not None:
            # Not alpha 0: mj_ray skips invisible geoms, and the capsules stay the ray and contact bodies.
            model.geom_rgba[np.delete(self.geom_ids, self.index["phone"]), 3] = GHOST_ALPHA
            self.skin.apply_shape(model, shape)

    def park(self, data: mujoco.MjData) -> None:
        """Move this slot out of sight."""
        data.mocap_pos[self.mocap_ids] = PARK_POS
        data.mocap_quat[self.mocap_ids] = (1.0, 0.0, 0.0, 0.0)
        if self.skin is not None:
            self.skin.show(data.model, False)

    def pose(self, data: mujoco.MjData, kp: np.ndarray) -> None:
        """Write mocap poses from (133,3) world-frame keypoints."""
        pos, quat = self.frames(kp)
        data.mocap_pos[self.mocap_ids] = pos
        data.mocap_quat[self.mocap_ids] = quat

    def frames(self, kp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n,3) positions and (n,4) quaternions of every body of BODY_NAMES for (133,3) keypoints."""
        return body_frames(kp, self.shape.head_half if self.shape else (0.09, 0.08, 0.115), self.phone_hand,
                           self.twist)


def body_frames(kp: np.ndarray, head_half, phone_hand: int | None = None,
                twist: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Poses of an avatar's bodies (BODY_NAMES order) for (133,3) keypoints; ``twist``: stable capsule twist."""
    names = AvatarGeoms.BODY_NAMES
    ext = np.vstack([kp, [kp[[5, 6]].mean(0), kp[[3, 4]].mean(0) + _HEAD_LIFT, kp[[17, 18]].mean(0),
                          kp[[20, 21]].mean(0)]])
    pos = np.empty((len(names), 3))
    quat = np.empty((len(names), 4))
    # Frames: torso (x forward, y left), head and hair, palms (x along the hand, y across).
    mid_sh, mid_hip = ext[133], 0.5 * (kp[11] + kp[12])
    up = mid_sh - mid_hip
    left = kp[5] - kp[6] + kp[11] - kp[12]
    head_c, head_left = ext[134], kp[3] - kp[4]
    lh, rh = kp[sk.LEFT_HAND_OFFSET: sk.LEFT_HAND_OFFSET + 21], kp[sk.RIGHT_HAND_OFFSET: sk.RIGHT_HAND_OFFSET + 21]
    xs = np.stack([_cross(left[None], up[None])[0], kp[0] - head_c, lh[9] - lh[0], rh[9] - rh[0]])
    ys = np.stack([left, head_left, lh[5] - lh[17], rh[5] - rh[17]])
    fq = _quat_from_axes(xs, ys)
    # Capsules: body bones and finger bones in one batch.
    a, b = ext[_CAPSULE_A], ext[_CAPSULE_B]
    pos[_CAPSULE_SLOTS] = 0.5 * (a + b)
    if twist:
        refs = np.stack([xs[0], up, ys[2], ys[3], lh[9] - lh[0], rh[9] - rh[0], ext[135] - kp[15],
                         ext[136] - kp[16], xs[1]])
        quat[_CAPSULE_SLOTS] = _quat_z_x(b - a, refs[_TWIST_REF], xs[0])
    else:
        quat[_CAPSULE_SLOTS] = _quat_z_to(b - a)
    i = _INDEX
    pos[i["torso"]], quat[i["torso"]] = 0.5 * (mid_sh + mid_hip), fq[0]
    hx, _, hz = head_half
    head_x = _unit(xs[1:2] - ys[1:2] * (np.dot(xs[1], ys[1]) / max(np.dot(ys[1], ys[1]), 1e-9)))[0]
    head_z = _unit(_cross(head_x[None], ys[1:2]))[0]
    pos[i["head"]], quat[i["head"]] = head_c, fq[1]
    pos[i["hair"]], quat[i["hair"]] = head_c - 0.12 * hx * head_x + 0.22 * hz * head_z, fq[1]
    for h, hand, name in ((0, lh, "l_palm"), (1, rh, "r_palm")):
        pos[i[name]], quat[i[name]] = 0.5 * (hand[0] + hand[9]), fq[2 + h]
    k = i["phone"]
    if phone_hand is None:
        pos[k], quat[k] = PARK_POS, (1.0, 0.0, 0.0, 0.0)
    else:
        hand = (lh, rh)[phone_hand]
        normal = _unit(_cross((hand[9] - hand[0])[None], (hand[5] - hand[17])[None]))[0]
        # Held in the palm: the phone lies on the palm side, long axis along the fingers.
        sign = 1.0 if phone_hand == 1 else -1.0
        pos[k] = 0.5 * (hand[0] + hand[9]) + sign * 0.025 * normal
        quat[k] = fq[2 + phone_hand]
    return pos, quat


def _quat_z_x(z: np.ndarray, ref: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """(n,4) quaternions of frames with z along rows of z and x along each ref's part normal to z."""
    z = _unit(z)
    x = ref - z * np.einsum("ij,ij->i", ref, z)[:, None]
    bad = np.einsum("ij,ij->i", x, x) < 1e-10 * np.maximum(np.einsum("ij,ij->i", ref, ref), 1e-12)
    if bad.any():   # ref along the bone: fall back to a second reference (the torso's up or forward)
        alt = np.where(abs(z[:, 2:3]) < 0.9, (0.0, 0.0, 1.0), fallback)[bad]
        x[bad] = alt - z[bad] * np.einsum("ij,ij->i", alt, z[bad])[:, None]
    x = _unit(x)
    return Rotation.from_matrix(np.stack([x, _cross(z, x), z], axis=2)).as_quat(scalar_first=True)


def _capsule_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Endpoint indices (into keypoints + 4 virtual points) and body slots of every capsule."""
    virt = {_MID_SHOULDER: 133, _HEAD_CENTRE: 134, _L_TOES: 135, _R_TOES: 136}
    names = AvatarGeoms.BODY_NAMES
    a = [virt.get(bone[1], bone[1]) for bone in _BONES]
    b = [virt.get(bone[2], bone[2]) for bone in _BONES]
    slots = [names.index(bone[0]) for bone in _BONES]
    for side, off in (("l", sk.LEFT_HAND_OFFSET), ("r", sk.RIGHT_HAND_OFFSET)):
        for k, (j, p) in enumerate(_FINGER_BONES):
            a.append(off + p)
            b.append(off + j)
            slots.append(names.index(f"{side}_finger{k}"))
    return np.array(a), np.array(b), np.array(slots)


_CAPSULE_A, _CAPSULE_B, _CAPSULE_SLOTS = _capsule_tables()
_INDEX = {n: k for k, n in enumerate(AvatarGeoms.BODY_NAMES)}

# Twist reference of each capsule (rows of ``refs`` in body_frames): 0 torso forward, 1 torso up,
# 2/3 left/right hand width, 4/5 left/right hand forward, 6/7 left/right foot, 8 head forward. The forearm
# turns with the hand (pronation), a finger about the hand's width axis (flexion keeps it normal to it).
_REF_OF_BONE = {"l_upper_arm": 0, "r_upper_arm": 0, "l_forearm": 2, "r_forearm": 3, "l_thigh": 0, "r_thigh": 0,
                "l_shin": 6, "r_shin": 7, "l_foot": 1, "r_foot": 1, "shoulders": 1, "hips": 1, "neck": 8}


def _twist_table() -> np.ndarray:
    refs = [_REF_OF_BONE[bone[0]] for bone in _BONES]
    for side in (0, 1):
        for j, _ in _FINGER_BONES:
            refs.append(4 + side if j <= 4 else 2 + side)   # the thumb twists about the hand's forward axis
    return np.array(refs)


_TWIST_REF = _twist_table()
