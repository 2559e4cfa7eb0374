"""Build the shipped human mesh (``assets/humans/``) from the MakeHuman base mesh, rig and weights.

    python -m sim.humans build [--source ../shared/assets/makehuman] [--triangles 5000]

Reads the ``body`` group and the two eye helpers, decimates the body by quadric edge collapse
(``fast-simplification``), collapses the 163 bones' weights onto the avatar's mocap bodies, labels
each triangle with a colour region and writes ``assets/humans/makehuman_lowpoly.npz`` and its README.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from sg.core.io import atomic_output, atomic_write_text
from sim.avatar import AvatarGeoms
from sim.humans.asset import ASSET_FORMAT, ASSET_PATH, MAX_INFLUENCES, REGIONS
from sim.humans.makehuman import MakeHumanError, read_obj, read_skeleton, read_weights
from sim.humans.rig import collapse_weights, rest_keypoints

SOURCE_FILES = ("base.obj", "default.mhskel", "default_weights.mhw")
SOURCE_COMMIT = "a8bc2d54ff0ac92e78ff71431b1023eda42bf482"
SOURCE_PATHS = {"base.obj": "makehuman/data/3dobjs/base.obj", "default.mhskel": "makehuman/data/rigs/default.mhskel",
                "default_weights.mhw": "makehuman/data/rigs/default_weights.mhw"}
EYES = ("helper-l-eye", "helper-r-eye")
_BUDGET = {"shoes": 0.4}   # toes are a fifth of the body's quads and invisible at 2 m: spend the triangles elsewhere


def _decimate(points: np.ndarray, tris: np.ndarray, target: int) -> tuple[np.ndarray, np.ndarray]:
    try:
        import fast_simplification
    except ImportError:
        raise ImportError("decimation needs fast-simplification: pip install fast-simplification") from None
    v, f = fast_simplification.simplify(points, tris.astype(np.int32), target_count=target, agg=5.0,
                                        preserve_border=True)
    used = np.unique(f)                       # drop vertices that no triangle kept
    remap = np.full(len(v), -1)
    remap[used] = np.arange(len(used))
    return v[used], remap[f]


def _sparse(weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The MAX_INFLUENCES largest body weights of each vertex, renormalised: (V,K) body index, (V,K) weight."""
    idx = np.argsort(-weights, axis=1)[:, :MAX_INFLUENCES]
    w = np.take_along_axis(weights, idx, axis=1)
    w[w < 0.02] = 0.0                          # drop slivers: fewer bones per vertex, no visible change
    w /= w.sum(1, keepdims=True)
    return idx.astype(np.uint8), w.astype(np.float32)


def _regions(verts: np.ndarray, faces: np.ndarray, dominant: np.ndarray, kp: np.ndarray, n_eye: int,
             polygon: np.ndarray | None = None) -> np.ndarray:
    """Colour region (index into REGIONS) of each triangle; the last ``n_eye`` triangles are the eyes.

    Clothing edges are cut by planes (waist, sleeves, neckline, shoe tops) rather than by the dominant
    body alone, whose boundaries zig-zag.
    """
    names = np.array(AvatarGeoms.BODY_NAMES)
    body_of = names[dominant]
    c = verts[faces].mean(1)
    if polygon is not None:   # classify whole quads: a cut through a quad's diagonal zig-zags
        total = np.zeros((polygon.max() + 1, 3))
        np.add.at(total, polygon, c)
        c = (total / np.bincount(polygon)[:, None])[polygon]
    region = np.full(len(faces), REGIONS.index("skin"))
    trunk = np.isin(body_of, ["torso", "shoulders", "hips", "neck", "l_thigh", "r_thigh"])
    waist_z = kp[[11, 12], 2].mean() + 0.09
    neck_z = kp[[5, 6], 2].mean() + np.where(c[:, 0] > kp[[5, 6], 0].mean(), 0.035, 0.06)
    shirt = trunk & (c[:, 2] > waist_z) & ((c[:, 2] < neck_z) | (np.abs(c[:, 1]) > 0.09))
    for sh, el, upper, fore in ((5, 7, "l_upper_arm", "l_forearm"), (6, 8, "r_upper_arm", "r_forearm")):
        arm = kp[el] - kp[sh]
        t = (c - kp[sh]) @ arm / float(arm @ arm)
        shirt |= np.isin(body_of, [upper, fore, "shoulders"]) & (t < 0.8)   # sleeves end above the elbow
    region[shirt] = REGIONS.index("shirt")
    legs = np.isin(body_of, ["hips", "l_thigh", "r_thigh", "l_shin", "r_shin", "torso"]) & (c[:, 2] <= waist_z)
    region[legs] = REGIONS.index("trousers")
    ankle_z = kp[[15, 16], 2].mean()
    region[np.isin(body_of, ["l_foot", "r_foot"]) | (c[:, 2] < ankle_z + 0.03)] = REGIONS.index("shoes")
    head = body_of == "head"
    eye = kp[[1, 2]]
    ear = kp[[3, 4]].mean(0)
    rel = c - ear
    # Short hair: the crown above the brow line, the back of the head down to the nape.
    hair = head & (((c[:, 2] > eye[:, 2].mean() + 0.045) & (c[:, 0] < eye[:, 0].mean() - 0.004))
                   | ((rel[:, 0] < -0.02) & (rel[:, 2] > -0.06)) | (c[:, 2] > eye[:, 2].mean() + 0.075))
    for e in eye:   # eyebrows: a band above each eye on the front of the face
        d = c - e
        hair |= head & (np.abs(d[:, 1]) < 0.024) & (d[:, 2] > 0.016) & (d[:, 2] < 0.027) & (d[:, 0] > 0.0)
    region[hair] = REGIONS.index("hair")
    if n_eye:
        region[len(faces) - n_eye:] = REGIONS.index("eyes")
    return region.astype(np.uint8)


def _border_vertices(tris: np.ndarray) -> int:
    """Vertices on the open border of a triangle set (edges used by one triangle)."""
    edges = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(edges, axis=0, return_counts=True)
    return len(np.unique(uniq[count == 1]))


def build(source: Path, triangles: int = 5000) -> dict:
    """Build the asset arrays from the MakeHuman files in ``source``."""
    for name in SOURCE_FILES:
        if not (source / name).is_file():
            raise MakeHumanError(f"{source / name}: missing (need {', '.join(SOURCE_FILES)})")
    obj = read_obj(source / "base.obj")
    if "body" not in obj.groups:
        raise MakeHumanError(f"{source / 'base.obj'}: no 'body' group")
    floor = obj.vertices[np.unique(obj.groups["body"]), 2].min()
    verts0 = obj.vertices - (0.0, 0.0, floor)   # soles on the floor
    rig = read_skeleton(source / "default.mhskel", verts0)
    weights = collapse_weights(read_weights(source / "default_weights.mhw", len(obj.vertices)), len(obj.vertices))
    kp = rest_keypoints(rig, verts0[np.unique(obj.groups["body"])])
    body_tris = obj.groups["body"]
    # Regions are cut on the full-resolution body and each is decimated with its border kept, so the
    # colour boundaries (waist, sleeves, neckline, hairline) stay as smooth as the original mesh's.
    face_region = _regions(verts0, body_tris, _dominant(weights, body_tris, obj.polygons["body"]), kp, 0,
                           obj.polygons["body"])
    parts_v, parts_f, parts_w, parts_r = [], [], [], []
    n = 0
    for r in range(len(REGIONS)):
        tris = body_tris[face_region == r]
        if not len(tris):
            continue
        ids = np.unique(tris)
        local = np.full(len(verts0), -1)
        local[ids] = np.arange(len(ids))
        # a region whose kept border is long needs room inside it, or it decimates into a cone
        share = triangles * len(tris) / len(body_tris) * _BUDGET.get(REGIONS[r], 1.0)
        target = max(round(share), 3 * _border_vertices(tris))
        v, f = _decimate(verts0[ids], local[tris], target)
        _, nearest = cKDTree(verts0[ids]).query(v)
        parts_v.append(v)
        parts_f.append(f + n)
        parts_w.append(weights[ids][nearest])
        parts_r.append(np.full(len(f), r))
        n += len(v)
    for g in EYES:
        tris = obj.groups.get(g)
        if tris is None:
            raise MakeHumanError(f"{source / 'base.obj'}: no {g!r} group")
        ids = np.unique(tris)
        local = np.full(len(verts0), -1)
        local[ids] = np.arange(len(ids)) + n
        parts_v.append(verts0[ids])
        parts_f.append(local[tris])
        parts_w.append(weights[ids])
        parts_r.append(np.full(len(tris), REGIONS.index("eyes")))
        n += len(ids)
    bone_index, bone_weight = _sparse(np.vstack(parts_w))
    return {"vertices": np.vstack(parts_v).astype(np.float32), "faces": np.vstack(parts_f).astype(np.uint16),
            "region": np.concatenate(parts_r).astype(np.uint8), "bone_index": bone_index, "bone_weight": bone_weight,
            "rest_keypoints": kp.astype(np.float32), "body_names": np.array(AvatarGeoms.BODY_NAMES),
            "regions": np.array(REGIONS)}


def _dominant(weights: np.ndarray, tris: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """The body with the largest weight summed over the corners of each triangle's polygon."""
    total = np.zeros((polygon.max() + 1, weights.shape[1]))
    np.add.at(total, polygon, weights[tris].sum(1))
    return np.argmax(total, axis=1)[polygon]


def checksums(source: Path) -> dict[str, str]:
    """SHA-256 of each input file."""
    return {name: hashlib.sha256((source / name).read_bytes()).hexdigest() for name in SOURCE_FILES}


def write(arrays: dict, source: Path, triangles: int, out: Path = ASSET_PATH) -> None:
    """Write the .npz (with its provenance in ``meta``) and the README beside it, atomically."""
    sums = checksums(source)
    n_body = int((arrays["region"] != REGIONS.index("eyes")).sum())
    meta = {"format": ASSET_FORMAT, "source": f"makehumancommunity/makehuman@{SOURCE_COMMIT}",
            "paths": SOURCE_PATHS, "sha256": sums, "licence": "CC0-1.0", "target_triangles": triangles,
            "command": f"python -m sim.humans build --triangles {triangles}"}
    with atomic_output(out) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, meta=json.dumps(meta), **arrays)
    sizes = {r: int((arrays["region"] == k).sum()) for k, r in enumerate(REGIONS)}
    readme = f"""# Human avatar mesh (CC0 1.0)

`{out.name}`: a decimated MakeHuman base mesh with skin weights on the avatar's mocap bodies, for
`WorldConfig(avatar="mesh")` (`sim.humans`). Built by

    python -m sim.humans build --triangles {triangles}

## Source

The public repository makehumancommunity/makehuman at commit `{SOURCE_COMMIT}`:

| file | path in that repository | SHA-256 of the input |
|---|---|---|
""" + "".join(f"| `{k}` | `{SOURCE_PATHS[k]}` | `{v}` |\n" for k, v in sums.items()) + f"""
The MakeHuman assets were released under **CC0 1.0** (public domain dedication, September 2020;
`LICENSE.ASSETS.md` in that repository). MakeHuman's code is AGPL; none of it is used: the readers,
the bone collapse and the skinning are this project's own (`sim/humans/`).

## What the build does

- keeps the `body` group (13,380 vertices, 26,756 triangles after splitting quads) and the
  `helper-l-eye` / `helper-r-eye` eyeballs; every other helper (tights, hair, teeth...) is dropped;
- labels each triangle of the full-resolution body with a colour region (below), then decimates
  each region by quadric edge collapse with its border kept (`fast-simplification`, {triangles}
  triangles shared by face count, the shoes' share times {_BUDGET['shoes']}) to {n_body} body triangles,
  {int(arrays['vertices'].shape[0])} vertices with the eyes;
- transfers the `default_weights.mhw` weights of the 163 bones of `default.mhskel`: each kept
  vertex takes the weights of its nearest original vertex, summed per avatar body (the upper arm,
  forearm, palm, 16 finger bones per hand, thigh, shin, foot, hips, torso, shoulders, neck and head
  bodies of `sim.avatar`), at most {MAX_INFLUENCES} bodies per vertex, renormalised;
- converts to the participant frame (x = 0.1 Z, y = 0.1 X, z = 0.1 Y of the OBJ; metres) with the
  soles at z = 0, and stores the rest pose as 133 COCO-WholeBody keypoints (`rest_keypoints`: the
  rig's joints, i.e. the centres of the `joint-*` cubes, for the limbs, hands and eyes; body vertices
  for the nose tip, the ears and the heels);
- regions (triangles kept): {', '.join(f'{r} {n}' for r, n in sizes.items())}.

Arrays: `vertices` (V,3) float32, `faces` (F,3) uint16, `region` (F,) uint8 into `regions`,
`bone_index` / `bone_weight` (V,{MAX_INFLUENCES}) into `body_names`, `rest_keypoints` (133,3), `meta` (JSON:
source, checksums, command).
"""
    atomic_write_text(out.with_name("README.md"), readme)
