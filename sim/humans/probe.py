"""Look at the avatars as a pose estimator would: head-camera frames of people waving, and MediaPipe's rates.

    python -m sim.humans probe --out runs/humans [--frames 30] [--distances 2 3.5]

For each avatar kind (capsule, mesh) and distance, renders ``frames`` head-camera frames of live-pool
participants waving, saves a few as PNG, and, when ``mediapipe`` is importable, runs MediaPipe
Holistic (model_complexity 1, tracking within each take) and reports the fraction of frames in which
it found the body, each hand and the face.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from sg.core.io import atomic_write_text  # noqa: E402
from sim.world import PersonSpec, World, WorldConfig  # noqa: E402

PARTS = ("body", "left_hand", "right_hand", "face")


def _holistic():
    try:
        import mediapipe as mp
    except ImportError:
        return None
    return mp.solutions.holistic.Holistic(static_image_mode=False, model_complexity=1)


def frames(avatar: str, distance: float, n: int, participants: int = 3, seed: int = 0):
    """Yield (participant, rgb) for ``n`` frames of waving takes spread over ``participants`` people."""
    from sim.motion.gestures import perform
    from sim.motion.participants import make_pool

    pool = make_pool("live")
    per = int(np.ceil(n / participants))
    with World(WorldConfig(avatar=avatar, lidar=None, robot_dynamics=False, max_people=1), seed=seed) as world:
        for k in range(participants):
            rec = perform(pool[k], "wave", 0)
            world.reset([PersonSpec(rec, distance, 0.0)], seed=seed)
            start, (s0, s1) = world.recording_start(0), rec.phases[0]
            times = start + np.linspace(s0, s1, per)
            for t in times:
                while world.t < t:
                    world.step()
                yield k, world.camera.read().rgb


def run(out: Path, n: int, distances: list[float], save: int = 2) -> dict:
    """Render, save PNGs, and measure MediaPipe detection rates (when importable)."""
    import cv2

    out.mkdir(parents=True, exist_ok=True)
    report: dict = {"frames": n, "mediapipe": None, "runs": {}}
    for avatar in ("capsule", "mesh"):
        for dist in distances:
            hits = {p: 0 for p in PARTS}
            count, saved, last, est, mp_s = 0, 0, -1, None, 0.0
            for k, rgb in frames(avatar, dist, n):
                if k != last:   # a new take: MediaPipe tracks within one take only
                    est = _holistic()
                    last = k
                if saved < save and k == 0 and count % 4 == 2:
                    cv2.imwrite(str(out / f"{avatar}_{dist:.1f}m_{saved}.png"), rgb[..., ::-1])
                    saved += 1
                count += 1
                if est is not None:
                    t0 = time.perf_counter()
                    res = est.process(np.ascontiguousarray(rgb))
                    mp_s += time.perf_counter() - t0
                    for part, lm in zip(PARTS, (res.pose_landmarks, res.left_hand_landmarks,
                                                res.right_hand_landmarks, res.face_landmarks)):
                        hits[part] += lm is not None
            row = {"frames": count}
            if est is not None:
                report["mediapipe"] = "Holistic, model_complexity 1, tracking"
                row |= {p: hits[p] / count for p in PARTS} | {"ms_per_frame": 1e3 * mp_s / count}
            report["runs"][f"{avatar}@{dist:.1f}m"] = row
            print(avatar, f"{dist:.1f} m", json.dumps(row))
    atomic_write_text(out / "probe.json", json.dumps(report, indent=2))
    return report
