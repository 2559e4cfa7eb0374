"""World benchmark: step + head-camera render + sensors per frame, for 1 and 3 people in view.

    python -m sim.bench                      # 1 and 3 people, 150 frames each, 640x480
    python -m sim.bench --people 1 2 3 --frames 300 --depth --out runs/bench.json
    python -m sim.bench --people 1 --avatar mesh   # the skinned MakeHuman people instead of capsules

Prints the median and 95th percentile of each part (wall milliseconds per frame), the process
CPU time per frame, and the frame rate. "step" is physics (17 substeps of the G1 with its arm
servos and support weld) + avatar replay + robot control; "render" the 640x480 RGB head
camera; "detect" the segmentation render and boxes; "pose" projection, ray visibility, noise.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from sg.core.machine import describe_machine  # noqa: E402
from sg.core.types import Track  # noqa: E402
from sim.sensors import SENSING_MODES, sensing_unavailable  # noqa: E402
from sim.world import PersonSpec, World, WorldConfig  # noqa: E402

PARTS = ("step", "render", "detect", "pose")
_PLACES = ((2.2, 0.0), (2.8, -0.3), (3.3, 0.3), (2.5, 0.35), (3.0, -0.35))


def _people(n: int) -> list[PersonSpec]:
    from sim.motion.gestures import GESTURES, perform
    from sim.motion.participants import make_pool

    pool = make_pool("live")
    return [PersonSpec(perform(pool[k % len(pool)], GESTURES[k % len(GESTURES)], 0), *_PLACES[k % len(_PLACES)])
            for k in range(n)]


def run(n_people: int, frames: int, config: WorldConfig, seed: int = 0) -> dict[str, np.ndarray]:
    """Per-frame seconds of each part for ``frames`` frames with ``n_people`` in view."""
    times = {p: np.zeros(frames) for p in PARTS + ("cpu",)}
    with World(config, seed=seed) as world:
        world.reset(_people(n_people), seed=seed)
        for _ in range(5):  # warm up: GL contexts, caches
            world.step()
            world.detector.detect(world.camera.read())
        for k in range(frames):
            c0 = time.process_time()
            t0 = time.perf_counter()
            world.step()
            t1 = time.perf_counter()
            frame = world.camera.read()
            t2 = time.perf_counter()
            det = world.detector.detect(frame)
            t3 = time.perf_counter()
            tracks = [Track(j, det.xyxy[j], float(det.score[j])) for j in range(len(det))]
            world.pose_estimator.estimate(frame, tracks)
            t4 = time.perf_counter()
            times["cpu"][k] = time.process_time() - c0
            for part, dt in zip(PARTS, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                times[part][k] = dt
    times["total"] = sum(times[p] for p in PARTS)
    return times


def summarize(times: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Median and p95 in milliseconds per part."""
    return {p: {"median_ms": float(np.median(v) * 1e3), "p95_ms": float(np.percentile(v, 95) * 1e3)}
            for p, v in times.items()}


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Every option's default in its help; the description keeps its own line breaks."""


def build_parser() -> argparse.ArgumentParser:
    """The ``python -m sim.bench`` argument parser."""
    p = argparse.ArgumentParser(prog="python -m sim.bench", formatter_class=_HelpFormatter,
                                description=__doc__ + "\nThe world and its sensors: docs/architecture.md.\n")
    p.add_argument("--people", type=int, nargs="+", default=[1, 3], help="people in view for each run")
    p.add_argument("--frames", type=int, default=150, help="frames timed per run")
    p.add_argument("--width", type=int, default=640, help="head-camera width in pixels")
    p.add_argument("--height", type=int, default=480, help="head-camera height in pixels")
    p.add_argument("--variant", default="indoor", choices=("indoor", "outdoor"), help="scene variant")
    p.add_argument("--sensing", default="rendered", choices=SENSING_MODES,
                   help="sensor mode (pixels: MediaPipe Holistic on the RGB, needs the pixels extra)")
    p.add_argument("--avatar", default="capsule", choices=("capsule", "mesh"),
                   help="what the camera sees of people: capsules, or the skinned MakeHuman mesh (sim.humans)")
    p.add_argument("--depth", action="store_true", help="also render the depth image every frame")
    p.add_argument("--no-physics", action="store_true", help="pose the robot kinematically (no MuJoCo stepping)")
    p.add_argument("--out", type=Path, default=None, help="also write the figures as JSON here; unset: print only")
    return p


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    p = build_parser()
    args = p.parse_args(argv)
    if args.frames < 1 or min(args.people) < 1:
        p.error("--frames and --people must be >= 1")
    reason = sensing_unavailable(args.sensing)
    if reason:
        p.error(f"--{reason}")
    config = WorldConfig(variant=args.variant, width=args.width, height=args.height, sensing=args.sensing,
                         depth=args.depth, robot_dynamics=not args.no_physics, max_people=max(args.people),
                         avatar=args.avatar)
    machine = f"{describe_machine()}, MUJOCO_GL={os.environ['MUJOCO_GL']}"
    print(f"sim.bench: {args.width}x{args.height}, {args.frames} frames, {args.variant}, {args.sensing}, {args.avatar}"
          f"{', depth' if args.depth else ''}; {machine}")
    cols = PARTS + ("total", "cpu")
    print(f"{'people':>6} " + " ".join(f"{part:>15}" for part in cols) + f" {'fps':>6}")
    report = {"config": vars(args) | {"out": str(args.out) if args.out else None}, "machine": machine, "runs": {}}
    for n in args.people:
        s = summarize(run(n, args.frames, config))
        report["runs"][str(n)] = s
        cells = " ".join(f"{s[part]['median_ms']:6.1f} ({s[part]['p95_ms']:5.1f})" for part in cols)
        print(f"{n:>6} {cells} {1000.0 / s['total']['median_ms']:6.1f}")
    print("cells: median (p95) wall milliseconds per frame; cpu: process CPU time per frame (all threads),"
          f" which contention does not inflate; load average {os.getloadavg()[0]:.1f}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_suffix(args.out.suffix + ".tmp")
        tmp.write_text(json.dumps(report, indent=2))
        os.replace(tmp, args.out)


if __name__ == "__main__":
    main()
