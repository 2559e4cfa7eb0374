"""Readers for the MakeHuman base mesh (``base.obj``), its default rig (``.mhskel``) and skin weights (``.mhw``).

Written for this project from the file formats (MakeHuman's own code is AGPL and none of it is
used). Positions are converted to the participant frame in metres: x = 0.1 Z, y = 0.1 X, z = 0.1 Y.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np


class MakeHumanError(ValueError):
    """A MakeHuman input file is missing a field or holds a malformed value."""


# OBJ decimetres (+Y up, faces +Z, left at +X) -> participant frame metres (x forward, y left, z up).
_AXES = np.array([[0.0, 0.0, 0.1], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]])


@dataclass
class ObjMesh:
    """Vertices of the whole OBJ (participant frame, metres) and the quads/triangles of each group."""

    vertices: np.ndarray                  # (V, 3) float64, every vertex of the file
    groups: dict[str, np.ndarray]         # group name -> (F, 3) int64 triangles (quads split)
    polygons: dict[str, np.ndarray]       # group name -> (F,) index of the file's polygon each triangle came from


def read_obj(path: str | Path) -> ObjMesh:
    """Read vertex positions and the faces of every group of a MakeHuman OBJ (UVs are ignored)."""
    path = Path(path)
    verts: list[list[float]] = []
    faces: dict[str, list[list[int]]] = {}
    polys: dict[str, list[int]] = {}
    group = "default"
    with path.open() as f:
        for n, line in enumerate(f, 1):
            if line.startswith("v "):
                try:
                    verts.append([float(t) for t in line.split()[1:4]])
                except ValueError:
                    raise MakeHumanError(f"{path}:{n}: vertex: cannot parse {line.strip()!r}") from None
            elif line.startswith("g "):
                group = line.split(maxsplit=1)[1].strip()
            elif line.startswith("f "):
                try:
                    idx = [int(t.split("/")[0]) - 1 for t in line.split()[1:]]
                except ValueError:
                    raise MakeHumanError(f"{path}:{n}: face: cannot parse {line.strip()!r}") from None
                if len(idx) < 3:
                    raise MakeHumanError(f"{path}:{n}: face: {len(idx)} corners, need 3 or 4")
                tri = faces.setdefault(group, [])
                poly = polys.setdefault(group, [])
                for k in range(1, len(idx) - 1):   # a fan: quads become two triangles
                    tri.append([idx[0], idx[k], idx[k + 1]])
                    poly.append(n)
    if not verts:
        raise MakeHumanError(f"{path}: no vertices ('v' lines)")
    v = np.asarray(verts) @ _AXES.T
    out = {g: np.asarray(t, np.int64) for g, t in faces.items()}
    for g, t in out.items():
        if t.min() < 0 or t.max() >= len(v):
            raise MakeHumanError(f"{path}: group {g!r}: a face index lies outside 1..{len(v)}")
    return ObjMesh(v, out, {g: np.unique(np.asarray(p), return_inverse=True)[1] for g, p in polys.items()})


@dataclass
class Rig:
    """The rig's bones: name -> parent (None at the root), and head/tail positions in the participant frame."""

    parent: dict[str, str | None]
    head: dict[str, np.ndarray]
    tail: dict[str, np.ndarray]


def read_skeleton(path: str | Path, vertices: np.ndarray) -> Rig:
    """Read a .mhskel; each joint is the centre of the OBJ vertices it names (a ``joint-*`` cube or one vertex)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
        bones, joints = doc["bones"], doc["joints"]
    except (json.JSONDecodeError, KeyError) as e:
        raise MakeHumanError(f"{path}: need a JSON object with 'bones' and 'joints' ({e})") from None

    def joint(name: str, field: str) -> np.ndarray:
        idx = joints.get(name)
        if not idx:
            raise MakeHumanError(f"{path}: bones.{field}: joint {name!r} is not in 'joints'")
        idx = np.asarray(idx, np.int64)
        if idx.min() < 0 or idx.max() >= len(vertices):
            raise MakeHumanError(f"{path}: joints.{name}: a vertex index lies outside the mesh")
        return vertices[idx].mean(0)

    parent, head, tail = {}, {}, {}
    for name, b in bones.items():
        parent[name] = b.get("parent")
        head[name] = joint(b["head"], f"{name}.head")
        tail[name] = joint(b["tail"], f"{name}.tail")
    for name, p in parent.items():
        if p is not None and p not in parent:
            raise MakeHumanError(f"{path}: bones.{name}.parent: unknown bone {p!r}")
    return Rig(parent, head, tail)


def read_weights(path: str | Path, n_vertices: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Read a .mhw: bone name -> (vertex indices, weights)."""
    path = Path(path)
    try:
        weights = json.loads(path.read_text())["weights"]
    except (json.JSONDecodeError, KeyError) as e:
        raise MakeHumanError(f"{path}: need a JSON object with 'weights' ({e})") from None
    out = {}
    for bone, pairs in weights.items():
        a = np.asarray(pairs, np.float64).reshape(-1, 2)
        idx = a[:, 0].astype(np.int64)
        if len(idx) and (idx.min() < 0 or idx.max() >= n_vertices):
            raise MakeHumanError(f"{path}: weights.{bone}: a vertex index lies outside 0..{n_vertices - 1}")
        out[bone] = (idx, a[:, 1])
    return out
