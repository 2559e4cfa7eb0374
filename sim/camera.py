"""The G1's offscreen head camera: RGB (and optional depth) frames, low-res segmentation, projection, rays.

Rendering uses ``mujoco.Renderer`` with ``MUJOCO_GL=egl`` by default; when no GL backend
works, ``RenderError`` says how to fix it.
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")


import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from sg.core.types import Frame  # noqa: E402
from sg.perception.camera_model import PinholeCamera  # noqa: E402
from sim.humans.skin import skin_owner_geoms  # noqa: E402

RAY_GROUPS = np.array([1, 1, 1, 0, 0, 0], dtype=np.uint8)  # props/floor, avatars, robot visuals; no colliders


class RenderError(RuntimeError):
    """The head camera cannot render (no working OpenGL backend)."""


def make_renderer(model: mujoco.MjModel, width: int, height: int) -> mujoco.Renderer:
    """A ``mujoco.Renderer``, or a RenderError that names the GL backend and how to fix it."""
    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as e:  # mujoco raises several types depending on the backend
        backend = os.environ.get("MUJOCO_GL", "<unset>")
        raise RenderError(
            f"head camera: cannot create an offscreen OpenGL context with MUJOCO_GL={backend} ({e}). "
            "Headless machines need EGL (Mesa: apt-get install libegl1 libgl1-mesa-dri) and MUJOCO_GL=egl, "
            "or OSMesa (apt-get install libosmesa6) with MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa."
        ) from None


class HeadCamera:
    """Renders the head camera of a world; implements sg's Camera."""

    def __init__(self, world, camera_name: str, width: int, height: int, depth: bool = False,
                 seg_downscale: int = 4):
        self._world = world
        self.name = camera_name
        self.depth_enabled = depth
        self.seg_downscale = seg_downscale
        self._size = (width, height)
        self._rgb: mujoco.Renderer | None = None
        self._depth: mujoco.Renderer | None = None
        self._seg: mujoco.Renderer | None = None
        self._frame_index = 0
        self.bind(world.model)

    def bind(self, model: mujoco.MjModel) -> None:
        """Resolve the camera in a (re)compiled model; renderers are recreated lazily."""
        self.close()
        self.cam_id = model.camera(self.name).id
        w, h = self._size
        self.intrinsics = PinholeCamera(w, h, math.radians(float(model.cam_fovy[self.cam_id])))
        self.cam_body = int(model.cam_bodyid[self.cam_id])
        # Skinned avatars (WorldConfig.avatar="mesh") render as skins: count their pixels as a geom of their avatar.
        self._skin_geom = skin_owner_geoms(model)

    # --- pose and projection ------------------------------------------------------------------
    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Camera position (3,) and rotation (3,3) (columns: right, up, backward) in the world."""
        d = self._world.data
        return d.cam_xpos[self.cam_id].copy(), d.cam_xmat[self.cam_id].reshape(3, 3).copy()

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project (N,3) world points: (N,2) pixels (x right, y down) and (N,) depth along the axis."""
        pos, rot = self.pose()
        pc = (points - pos) @ rot
        z = -pc[:, 2]
        zs = np.where(z > 1e-6, z, 1e-6)
        f = self.intrinsics.focal_px
        uv = np.stack([0.5 * self.intrinsics.width + f * pc[:, 0] / zs,
                       0.5 * self.intrinsics.height - f * pc[:, 1] / zs], axis=1)
        return uv, z

    def ray_hits(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cast one ray per point from the camera: (distance to point, hit distance (inf if none), hit geom)."""
        m, d = self._world.model, self._world.data
        pos, _ = self.pose()
        vec = points - pos
        dist = np.linalg.norm(vec, axis=1)
        n = len(points)
        geomid = np.full(n, -1, dtype=np.int32)
        hit = np.zeros(n, dtype=np.float64)
        mujoco.mj_multiRay(m, d, pos, (vec / np.maximum(dist[:, None], 1e-9)).flatten(), RAY_GROUPS, 1,
                           self.cam_body, geomid, hit, None, n, float(dist.max() + 1.0) if n else 1.0)
        hit = np.where(geomid < 0, np.inf, hit)
        return dist, hit, geomid

    # --- rendering -----------------------------------------------------------------------------
    def read(self) -> Frame:
        """Render the head camera at the world's current time."""
        w, h = self._size
        if self._rgb is None:
            self._rgb = make_renderer(self._world.model, w, h)
        self._rgb.update_scene(self._world.data, camera=self.cam_id)
        rgb = self._rgb.render().copy()
        depth = None
        if self.depth_enabled:
            if self._depth is None:
                self._depth = make_renderer(self._world.model, w, h)
                self._depth.enable_depth_rendering()
            self._depth.update_scene(self._world.data, camera=self.cam_id)
            depth = self._depth.render().astype(np.float32)
        frame = Frame(rgb=rgb, t=self._world.t, index=self._frame_index, depth=depth)
        self._frame_index += 1
        return frame

    def segmentation(self) -> np.ndarray:
        """(h/s, w/s) int32 geom id per pixel (-1 for background) at the reduced segmentation resolution."""
        w, h = self._size
        s = self.seg_downscale
        if self._seg is None:
            self._seg = make_renderer(self._world.model, w // s, h // s)
            self._seg.enable_segmentation_rendering()
        self._seg.update_scene(self._world.data, camera=self.cam_id)
        seg = self._seg.render()
        ids = seg[..., 0].astype(np.int32)
        kind = seg[..., 1]
        skin = kind == int(mujoco.mjtObj.mjOBJ_SKIN)
        if skin.any():
            ids[skin] = self._skin_geom[ids[skin]]
        ids[(kind != int(mujoco.mjtObj.mjOBJ_GEOM)) & ~skin] = -1
        return ids

    def reset_index(self) -> None:
        """Restart frame numbering (a new episode)."""
        self._frame_index = 0

    def close(self) -> None:
        """Release the renderers (GL contexts)."""
        for r in (self._rgb, self._depth, self._seg):
            if r is not None:
                r.close()
        self._rgb = self._depth = self._seg = None
