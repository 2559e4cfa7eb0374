"""The human mesh as MuJoCo skins on one avatar slot's mocap bodies, refitted to each participant.

One skin per colour region (skin, shirt, trousers, shoes, hair, eyes), each bound to the bodies
that carry its vertices. The bind pose is the mesh's rest pose with the bodies posed from the
rest keypoints (``sim.avatar.body_frames`` with stable twist). At each reset ``apply_shape``
rescales the rest mesh to the participant (segment lengths from the recording, girth from the
stature, head points from the recording's face) and writes ``skin_vert``, the bind poses and the
colours into the compiled model: no recompile.
"""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from sg.core import skeleton as sk
from sim.avatar import _CAPSULE_A, _CAPSULE_B, _CAPSULE_SLOTS, _FINGER_BONES, _HEAD_LIFT, AvatarGeoms, \
    AvatarShape, body_frames
from sim.humans.asset import REGIONS, HumanMesh

_EYE_RGBA = [0.05, 0.04, 0.04, 1.0]
HIDDEN_SKIN_GROUP = 5      # mjvOption.skingroup leaves groups 3-5 off: skins there are neither skinned nor drawn
_HEAD_HALF = (0.09, 0.08, 0.115)
_RATIO = (0.5, 2.0)        # a participant segment is 0.5..2 times the rest mesh's (guards odd recordings)
_LIMB_CHAINS = ((5, 7, "l_upper_arm"), (7, 9, "l_forearm"), (6, 8, "r_upper_arm"), (8, 10, "r_forearm"),
                (11, 13, "l_thigh"), (13, 15, "l_shin"), (12, 14, "r_thigh"), (14, 16, "r_shin"))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-9)


def _extend(kp: np.ndarray) -> np.ndarray:
    """Keypoints plus the avatar's virtual points (mid-shoulder, head centre, toe midpoints), as in body_frames."""
    return np.vstack([kp, [kp[[5, 6]].mean(0), kp[[3, 4]].mean(0) + _HEAD_LIFT, kp[[17, 18]].mean(0),
                           kp[[20, 21]].mean(0)]])


def participant_rest(rest: np.ndarray, shape: AvatarShape) -> np.ndarray:
    """(133,3) rest keypoints with the participant's segment lengths and head points (directions of ``rest``)."""
    kp = rest.copy()

    def length(old: float, new: float) -> float:
        return float(np.clip(new, _RATIO[0] * old, _RATIO[1] * old))

    def place(a: int, b: int, new_len: float) -> None:
        d = rest[b] - rest[a]
        kp[b] = kp[a] + _unit(d) * length(float(np.linalg.norm(d)), new_len)

    half = shape.bone_half
    mid_hip = rest[[11, 12]].mean(0)
    up = rest[[5, 6]].mean(0) - mid_hip
    mid_sh = mid_hip + _unit(up) * length(float(np.linalg.norm(up)), 2 * shape.torso_half[2])
    for a, b, name, centre in ((11, 12, "hips", mid_hip), (5, 6, "shoulders", mid_sh)):
        d = rest[a] - rest[b]
        w = length(float(np.linalg.norm(d)), 2 * half[name])
        kp[a], kp[b] = centre + 0.5 * w * _unit(d), centre - 0.5 * w * _unit(d)
    for a, b, name in _LIMB_CHAINS:
        place(a, b, 2 * half[name])
    for ankle, toes, name in ((15, (17, 18, 19), "l_foot"), (16, (20, 21, 22), "r_foot")):
        old = float(np.linalg.norm(rest[list(toes[:2])].mean(0) - rest[ankle]))
        r = length(old, 2 * half[name]) / max(old, 1e-9)
        kp[list(toes)] = kp[ankle] + (rest[list(toes)] - rest[ankle]) * r
    # Head: the centre on the neck; nose and ears where the participant's recording has them.
    old_mid_sh = rest[[5, 6]].mean(0)
    old_head = rest[[3, 4]].mean(0) + _HEAD_LIFT
    neck = old_head - old_mid_sh
    head = mid_sh + _unit(neck) * length(float(np.linalg.norm(neck)), 2 * half["neck"])
    old_face = rest[[0, 3, 4]] - old_head
    offsets = old_face if shape.face_offsets is None else np.asarray(shape.face_offsets, np.float64)
    s = head_scale(rest, offsets, shape)
    kp[1:3] = head + (rest[1:3] - old_head) * s
    kp[sk.FACE] = head + (rest[sk.FACE] - old_head) * s
    kp[[0, 3, 4]] = head + offsets    # the offsets' ears average to -_HEAD_LIFT, so the head centre stays put
    # Hands: palm points by the palm length, then each finger bone by its own length.
    for h, off in enumerate((sk.LEFT_HAND_OFFSET, sk.RIGHT_HAND_OFFSET)):
        kp[off] = kp[9 + h]
        old_palm = float(np.linalg.norm(rest[off + 9] - rest[off]))
        palm = length(old_palm, 2 * shape.palm_half[h, 0]) / max(old_palm, 1e-9)
        for j, p in enumerate(sk.HAND21_PARENTS):
            if p < 0:
                continue
            d = rest[off + j] - rest[off + p]
            if (j, p) in _FINGER_BONES:
                new = length(float(np.linalg.norm(d)), 2 * shape.finger_half[h, _FINGER_BONES.index((j, p))])
            else:
                new = float(np.linalg.norm(d)) * palm
            kp[off + j] = kp[off + p] + _unit(d) * new
    return kp


def head_scale(rest: np.ndarray, offsets: np.ndarray, shape: AvatarShape) -> float:
    """Uniform scale of the head mesh: the participant's ear width over the rest mesh's, within 0.8..1.25 of girth."""
    old = float(np.linalg.norm(rest[3] - rest[4]))
    new = float(np.linalg.norm(offsets[1] - offsets[2]))
    g = girth(shape)
    return float(np.clip(new / max(old, 1e-9), 0.8 * g, 1.25 * g))


def girth(shape: AvatarShape, rest_stature: float = 1.666) -> float:
    """Scale across the limbs: the participant's stature over the rest mesh's."""
    return 1.75 * shape.scale / rest_stature


def body_scales(rest: np.ndarray, kp: np.ndarray, g: float, s_head: float) -> np.ndarray:
    """(n_bodies, 3) scale of each body's local axes from the rest keypoints to the participant's ``kp``."""
    names = AvatarGeoms.BODY_NAMES
    S = np.ones((len(names), 3))
    e0, e1 = _extend(rest), _extend(kp)

    def ratio(a, b) -> np.ndarray:
        return np.linalg.norm(e1[b] - e1[a], axis=-1) / np.maximum(np.linalg.norm(e0[b] - e0[a], axis=-1), 1e-9)

    S[_CAPSULE_SLOTS] = np.stack([np.full(len(_CAPSULE_A), g), np.full(len(_CAPSULE_A), g),
                                  ratio(_CAPSULE_A, _CAPSULE_B)], axis=1)
    torso_w = 0.5 * (ratio(5, 6) + ratio(11, 12))
    torso_h = float(np.linalg.norm(e1[133] - kp[[11, 12]].mean(0))
                    / max(float(np.linalg.norm(e0[133] - rest[[11, 12]].mean(0))), 1e-9))
    S[names.index("torso")] = (g, torso_w, torso_h)
    S[names.index("head")] = S[names.index("hair")] = s_head
    for h, off in enumerate((sk.LEFT_HAND_OFFSET, sk.RIGHT_HAND_OFFSET)):
        S[names.index(("l_palm", "r_palm")[h])] = (ratio(off, off + 9), ratio(off + 5, off + 17), g)
    return S


def fit_vertices(mesh: HumanMesh, kp: np.ndarray, S: np.ndarray, twist: bool = True
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rest vertices moved onto the participant's rest bodies: (V,3) vertices, (n,3) body positions, (n,4) quats.

    Each vertex is expressed in each of its bodies' rest frames, scaled along that body's axes, put
    back at the body's new position with the rest orientation (so the mesh stays upright whatever the
    participant's head frame is) and blended with the skin weights.
    """
    p0, q0 = body_frames(mesh.rest_keypoints, _HEAD_HALF, None, twist)
    p1, q1 = body_frames(kp, _HEAD_HALF, None, twist)
    R0 = Rotation.from_quat(q0, scalar_first=True).as_matrix()            # (n,3,3)
    bi, w = mesh.bone_index, mesh.bone_weight                              # (V,K)
    local = np.einsum("vkji,vkj->vki", R0[bi], mesh.vertices[:, None, :] - p0[bi])
    moved = p1[bi] + np.einsum("vkij,vkj->vki", R0[bi], local * S[bi])
    return np.einsum("vk,vki->vi", w, moved), p1, q1


class HumanSkin:
    """The skins of one avatar slot (one per colour region) and how to refit and recolour them."""

    def __init__(self, prefix: str, mesh: HumanMesh, parts: list[tuple[str, np.ndarray, np.ndarray]], group: int):
        self.prefix, self.mesh, self.group = prefix, mesh, group
        self.parts = parts          # (region, mesh vertex ids of the skin, body indices of its bones)

    @classmethod
    def add_to_spec(cls, spec: mujoco.MjSpec, prefix: str, mesh: HumanMesh, group: int) -> "HumanSkin":
        """Add the skins (bound in the mesh's rest pose) and their matte materials to ``spec``."""
        names = AvatarGeoms.BODY_NAMES
        pos, quat = body_frames(mesh.rest_keypoints, _HEAD_HALF, None, True)
        dense = mesh.dense_weights()
        parts = []
        for r, region in enumerate(REGIONS):
            faces = mesh.faces[mesh.region == r]
            if not len(faces):
                continue
            vids, local = np.unique(faces, return_inverse=True)
            bodies = np.flatnonzero(dense[vids].sum(0) > 0)
            mat = spec.add_material(name=f"{prefix}skin_{region}", specular=0.15, shininess=0.2, rgba=[0.6, 0.6, 0.6, 1])
            skin = spec.add_skin(name=f"{prefix}skin_{region}")
            skin.material = mat.name
            skin.group = group
            skin.vert = mesh.vertices[vids].ravel().tolist()
            skin.face = local.reshape(-1).astype(int).tolist()
            skin.bodyname = [f"{prefix}{names[b]}" for b in bodies]
            skin.bindpos = pos[bodies].ravel().tolist()
            skin.bindquat = quat[bodies].ravel().tolist()
            ids, weights = [], []
            for b in bodies:
                on = np.flatnonzero(dense[vids, b] > 0)
                ids.append(on.tolist())
                weights.append(dense[vids[on], b].tolist())
            skin.vertid, skin.vertweight = ids, weights
            parts.append((region, vids, bodies))
        return cls(prefix, mesh, parts, group)

    def bind(self, model: mujoco.MjModel) -> None:
        """Resolve the skins and materials in a compiled model."""
        self.skin_ids = [model.skin(f"{self.prefix}skin_{r}").id for r, _, _ in self.parts]
        self.mat_ids = [model.material(f"{self.prefix}skin_{r}").id for r, _, _ in self.parts]

    def show(self, model: mujoco.MjModel, visible: bool) -> None:
        """Show or hide this slot's skins (a parked slot's skins would still be skinned every frame)."""
        model.skin_group[self.skin_ids] = self.group if visible else HIDDEN_SKIN_GROUP

    def apply_shape(self, model: mujoco.MjModel, shape: AvatarShape) -> None:
        """Refit the skins to one participant and colour them from ``shape.colours`` (no recompile)."""
        self.show(model, True)
        rest = self.mesh.rest_keypoints
        kp = participant_rest(rest, shape)
        offsets = kp[[0, 3, 4]] - (kp[[3, 4]].mean(0) + _HEAD_LIFT)
        S = body_scales(rest, kp, girth(shape), head_scale(rest, offsets, shape))
        verts, pos, quat = fit_vertices(self.mesh, kp, S)
        c = shape.colours
        for (region, vids, bodies), s, m in zip(self.parts, self.skin_ids, self.mat_ids):
            adr, n = model.skin_vertadr[s], model.skin_vertnum[s]
            model.skin_vert[adr: adr + n] = verts[vids]
            b0, nb = model.skin_boneadr[s], model.skin_bonenum[s]
            model.skin_bonebindpos[b0: b0 + nb] = pos[bodies]
            model.skin_bonebindquat[b0: b0 + nb] = quat[bodies]
            model.mat_rgba[m] = _EYE_RGBA if region == "eyes" else c.get(region, c["skin"])


def skin_owner_geoms(model: mujoco.MjModel) -> np.ndarray:
    """(nskin,) a geom of the body each skin's first bone is (-1 for a skin without bones).

    For segmentation: a skinned avatar's pixels are skin pixels, and mapping each skin to one of its
    avatar's geoms lets code that keys people by geom (``World.geom_owner``) count them.
    """
    out = np.full(model.nskin, -1, dtype=np.int32)
    for s in range(model.nskin):
        if model.skin_bonenum[s]:
            body = model.skin_bonebodyid[model.skin_boneadr[s]]
            if model.body_geomnum[body]:
                out[s] = model.body_geomadr[body]
    return out
