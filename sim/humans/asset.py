"""The shipped human mesh (``assets/humans/makehuman_lowpoly.npz``): loading and validation."""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sg.core.assets import ASSETS
from sim.avatar import AvatarGeoms

ASSET_FORMAT = "sg-human-mesh/1"
ASSET_PATH = ASSETS / "humans" / "makehuman_lowpoly.npz"
MAX_INFLUENCES = 4
REGIONS = ("skin", "shirt", "trousers", "shoes", "hair", "eyes")


class HumanAssetError(ValueError):
    """The human mesh file is missing or malformed (names the file and the field)."""


@dataclass(frozen=True)
class HumanMesh:
    """A skinned rest mesh: vertices (participant frame, soles at z=0), triangles, regions, body weights."""

    vertices: np.ndarray        # (V,3) float64
    faces: np.ndarray           # (F,3) int64
    region: np.ndarray          # (F,) index into REGIONS
    bone_index: np.ndarray      # (V,K) index into AvatarGeoms.BODY_NAMES
    bone_weight: np.ndarray     # (V,K), rows sum to 1
    rest_keypoints: np.ndarray  # (133,3) the rest pose as COCO-WholeBody keypoints
    meta: dict

    def dense_weights(self) -> np.ndarray:
        """(V, n_bodies) weights over AvatarGeoms.BODY_NAMES."""
        out = np.zeros((len(self.vertices), len(AvatarGeoms.BODY_NAMES)))
        np.add.at(out, (np.arange(len(self.vertices))[:, None], self.bone_index), self.bone_weight)
        return out


def load_human_mesh(path: str | Path = ASSET_PATH) -> HumanMesh:
    """Load and check a human mesh .npz (default: the shipped asset; rebuild with ``python -m sim.humans build``)."""
    path = Path(path)
    if not path.is_file():
        raise HumanAssetError(f"{path}: missing; build it with `python -m sim.humans build`")
    return _load(str(path), path.stat().st_mtime_ns)


@functools.lru_cache(maxsize=4)
def _load(path: str, _mtime: int) -> HumanMesh:
    try:
        z = np.load(path, allow_pickle=False)
        meta = json.loads(str(z["meta"]))
        fields = {k: z[k] for k in ("vertices", "faces", "region", "bone_index", "bone_weight", "rest_keypoints",
                                    "body_names", "regions")}
    except (OSError, ValueError, KeyError) as e:
        raise HumanAssetError(f"{path}: not a human mesh file ({e})") from None
    if meta.get("format") != ASSET_FORMAT:
        raise HumanAssetError(f"{path}: meta.format: {meta.get('format')!r}, need {ASSET_FORMAT!r}")
    if list(fields["body_names"]) != list(AvatarGeoms.BODY_NAMES):
        raise HumanAssetError(f"{path}: body_names: do not match sim.avatar's bodies (rebuild the asset)")
    if tuple(fields["regions"]) != REGIONS:
        raise HumanAssetError(f"{path}: regions: {tuple(fields['regions'])}, need {REGIONS}")
    v, f = fields["vertices"].astype(np.float64), fields["faces"].astype(np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or f.max() >= len(v):
        raise HumanAssetError(f"{path}: vertices/faces: shapes {v.shape}/{f.shape} or indices out of range")
    w = fields["bone_weight"].astype(np.float64)
    if fields["bone_index"].shape != w.shape or w.shape[0] != len(v) or not np.allclose(w.sum(1), 1.0, atol=1e-4):
        raise HumanAssetError(f"{path}: bone_weight: need (V,K) rows summing to 1")
    if fields["region"].shape != (len(f),) or fields["region"].max() >= len(REGIONS):
        raise HumanAssetError(f"{path}: region: need one index < {len(REGIONS)} per face")
    for a in (v, f, w):
        a.setflags(write=False)
    return HumanMesh(v, f, fields["region"].astype(np.int64), fields["bone_index"].astype(np.int64), w,
                     fields["rest_keypoints"].astype(np.float64), meta)
