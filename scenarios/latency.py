"""``python -m scenarios.latency --people 1 3``: per-module latency per frame (P3, paper Table 3).

For each people count, live-pool participants stand in front of the simulated G1 (spread
across the camera's view) and perform gestures while the robot's loop (``sg.runtime.loop.GreeterLoop``,
wired by ``scenarios.trial.make_closed_loop``) runs for ``--frames`` frames after a warm-up.
Each frame is timed per module: head-camera render (around ``camera.read()``), detection,
tracking, pose, skeleton construction + gesture model (the stack's timings), controller (the
loop's robot observe + policy + robot tick). The policy's commands are decided (and timed) but
dropped, so the robot holds its position and every participant stays in view.

The recognizer classifies each person every ``stride`` (8) frames, people at staggered phases
(``sg.perception.track_windows``); its per-frame median is therefore the cost of a frame without
classification, and the table adds rows over classification frames: the model's cost and how many
windows each such frame classified.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Sequence

import numpy as np

from scenarios.report import RunFolder
from scenarios.trial import ClosedLoop, ProtocolError, make_closed_loop, trial_seed
from sg.core.assets import DEFAULT_CHECKPOINT
from sg.core.cli import make_parser
from sg.core.io import atomic_write_json, atomic_write_text
from sg.core.machine import describe_machine
from sg.core.types import Command
from sg.runtime.backends import CheckpointMissing, load_recognizer
from sim.scene import AVATAR_KINDS
from sim.sensors import SENSING_MODES
from sim.world import WorldConfig

# Paper Table 3 (NVIDIA Jetson Thor, TensorRT FP16 for detection and pose), milliseconds.
PAPER_TABLE3_MS = {"render": None, "detection": 5.0, "tracking": 1.0, "pose": 8.0, "recognition": 11.0, "controller": None}
PAPER_TOTAL_MS = {1: 25.0, 3: 42.0}
PAPER_MACHINE = "NVIDIA Jetson Thor (robot-mounted), YOLO11n + RTMW-l as TensorRT FP16 engines"
MODULES = ("render", "detection", "tracking", "pose", "recognition", "controller")
MODULE_TITLES = {"render": "Head-camera render (sim only)", "detection": "Person detection",
                 "tracking": "BoT-SORT tracking", "pose": "Pose estimation",
                 "recognition": "Skeleton + gesture model", "controller": "Controller"}
GESTURE_CYCLE = ("wave", "come", "phone_call", "stop", "thumbs_up")
HISTOGRAMS_NAME = "latency_histograms.png"   # per-module histograms in the run folder, embedded in report.md


def scene_people(n: int, frames: int, fps: float = 30.0):
    """``n`` live-pool PersonSpecs spread across the view, performing long enough for ``frames``."""
    from sim.motion.gestures import perform
    from sim.motion.participants import make_pool
    from sim.world import PersonSpec

    pool = make_pool("live")
    if n > len(pool):
        raise ProtocolError(f"--people {n}: the live pool has {len(pool)} participants")
    duration = frames / fps + 1.0
    bearings = np.linspace(-0.3, 0.3, n) if n > 1 else np.zeros(1)
    people = []
    for i in range(n):
        rec = perform(pool[i], GESTURE_CYCLE[i % len(GESTURE_CYCLE)], 0, lead_in_s=1.0, tail_s=duration, fps=fps)
        people.append(PersonSpec(recording=rec, distance=2.2 + 0.3 * (i % 2), bearing=float(bearings[i])))
    return people


class TimedCamera:
    """A camera that times each read: the head-camera render, in simulation."""

    def __init__(self, camera):
        self.camera = camera
        self.read_s = float("nan")

    def read(self):
        """The wrapped camera's frame; ``read_s`` is how long it took."""
        t0 = time.perf_counter()
        try:
            return self.camera.read()
        finally:
            self.read_s = time.perf_counter() - t0

    def close(self) -> None:
        """Close the wrapped camera."""
        self.camera.close()


class DecideOnly:
    """A policy that decides as ``policy`` does and sends nothing: the robot holds its position."""

    def __init__(self, policy):
        self.policy = policy

    def decide(self, obs, now: float) -> Command | None:
        """Run the wrapped policy's decision (its cost is the measurement) and drop the command."""
        self.policy.decide(obs, now)
        return None

    def reset(self) -> None:
        """Reset the wrapped policy."""
        self.policy.reset()


def make_latency_loop(recognizer, sensing: str = "rendered", seed: int = 0, avatar: str = "capsule") -> ClosedLoop:
    """The closed loop with a timed camera and a policy whose commands are dropped."""
    closed = make_closed_loop(recognizer, sensing=sensing, world_seed=seed, camera_wrapper=TimedCamera,
                              world_config=WorldConfig(avatar=avatar))
    closed.loop.policy = DecideOnly(closed.loop.policy)
    return closed


def measure(closed: ClosedLoop, n_people: int, frames: int, warmup: int, seed: int) -> dict[str, np.ndarray]:
    """Per-frame module times (seconds) over ``frames`` loop steps after ``warmup``; plus people in view."""
    world, loop = closed.world, closed.loop
    world.reset(scene_people(n_people, frames + warmup, float(world.config.fps)), seed=trial_seed(seed, n_people))
    loop.reset(float(world.t))
    rows: dict[str, list[float]] = {m: [] for m in (*MODULES, "classified", "tracks")}
    for k in range(warmup + frames):
        step = loop.step()
        world.step()
        if k < warmup:
            continue
        output = step.output
        rows["render"].append(loop.camera.read_s)
        for m in ("detection", "tracking", "pose", "recognition"):
            rows[m].append(float(output.timings.get(m, np.nan)))
        rows["controller"].append(step.controller_s)
        rows["classified"].append(float(len(output.predictions)))   # windows classified this frame
        rows["tracks"].append(float(len(output.tracks)))
    out = {k: np.asarray(v) for k, v in rows.items()}
    out["total_no_render"] = sum(out[m] for m in MODULES if m != "render")
    out["total"] = out["total_no_render"] + out["render"]
    return out


def _ms(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q) * 1000.0) if x.size else float("nan")


def summarize_latency(times: dict[str, np.ndarray]) -> dict:
    """Median and p95 in ms per module and total, plus the classification-frame model cost."""
    s = {m: {"median_ms": _ms(times[m], 50), "p95_ms": _ms(times[m], 95)} for m in (*MODULES, "total_no_render", "total")}
    cls = times["classified"] > 0
    s["recognition_classifying"] = {"median_ms": _ms(times["recognition"][cls], 50),
                                    "p95_ms": _ms(times["recognition"][cls], 95), "frames": int(cls.sum()),
                                    "mean_windows": float(times["classified"][cls].mean()) if cls.any() else 0.0,
                                    "max_windows": int(times["classified"].max()) if cls.any() else 0}
    s["frames"] = int(times["render"].size)
    s["mean_tracks"] = float(times["tracks"].mean()) if times["tracks"].size else 0.0
    return s


def format_table3(results: dict[int, dict], machine: str) -> str:
    """Paper Table 3 layout: module rows, ours (median / p95 per people count) beside the paper's."""
    counts = sorted(results)
    header = ["Module"] + [f"{n} person{'s' if n > 1 else ''}: median / p95" for n in counts] + ["paper (Thor)"]
    rows = []
    fmt = lambda d: f"{d['median_ms']:.1f} / {d['p95_ms']:.1f} ms"
    for m in MODULES:
        paper = PAPER_TABLE3_MS[m]
        rows.append([MODULE_TITLES[m]] + [fmt(results[n][m]) for n in counts] + ["--" if paper is None else f"{paper:.0f} ms"])
    rows.append(["  model, classification frames only"] + [fmt(results[n]["recognition_classifying"]) for n in counts] + ["11 ms"])
    rows.append(["  windows per such frame: mean / max"]
                + [f"{results[n]['recognition_classifying']['mean_windows']:.2f} / {results[n]['recognition_classifying']['max_windows']}"
                   for n in counts] + ["--"])
    rows.append(["Total without render"] + [fmt(results[n]["total_no_render"]) for n in counts]
                + [" / ".join(f"{PAPER_TOTAL_MS[n]:.0f} ms ({n}p)" for n in counts if n in PAPER_TOTAL_MS) or "--"])
    rows.append(["Total with render"] + [fmt(results[n]["total"]) for n in counts] + ["--"])
    rows.append(["frames (mean tracks in view)"] + [f"{results[n]['frames']} ({results[n]['mean_tracks']:.2f})" for n in counts] + ["--"])
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    line = lambda r: "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip()
    return "\n".join([f"Machine: {machine}", f"Paper:   {PAPER_MACHINE}", "",
                      line(header), "  ".join("-" * w for w in widths), *map(line, rows)]) + "\n"


def build_parser() -> argparse.ArgumentParser:
    """The CLI of the latency protocol."""
    p = make_parser("python -m scenarios.latency", "Measure per-module latency per frame of the closed loop (paper Table 3) for 1 and 3 people "
                    "(the protocol: docs/protocols.md).")
    p.add_argument("--people", type=int, nargs="+", default=[1, 3], help="people counts to measure")
    p.add_argument("--frames", type=int, default=300, help="timed frames per people count (P3 asks for >= 300)")
    p.add_argument("--warmup", type=int, default=30, help="untimed frames first (allocations, first forward pass)")
    p.add_argument("--sensing", choices=SENSING_MODES, default="rendered",
                   help="rendered head camera, ground-truth keypoints, or MediaPipe Holistic on the pixels")
    p.add_argument("--avatar", choices=AVATAR_KINDS, default="capsule",
                   help="what the camera sees of people: capsules, or skinned MakeHuman people (pixel sensing needs "
                        "them: docs/sensing.md)")
    p.add_argument("--checkpoint", default=DEFAULT_CHECKPOINT, help="recognizer checkpoint")
    p.add_argument("--backend", choices=("torch", "onnx", "auto"), default="torch",
                   help="recognizer inference: torch (PyTorch, as the paper's Table 3), onnx (ONNX Runtime), auto")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (0: automatic, 1 when other processes already fill the cores, else all "
                        "cores); the default 1 avoids oversubscription on a shared CPU, as the measurement is defined")
    p.add_argument("--seed", type=int, default=0, help="seed of the world")
    p.add_argument("--out", default="runs", help="root folder of run folders (writes <out>/latency-<UTC time>/)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point."""
    args = build_parser().parse_args(argv)
    if args.frames < 1 or args.warmup < 0 or any(n < 1 for n in args.people) or args.threads < 0:
        print("error: --frames must be >= 1, --warmup >= 0, --threads >= 0 and every --people >= 1", file=sys.stderr)
        return 2
    import torch
    from tqdm import tqdm

    from sg.recognition.train import auto_threads

    torch.set_num_threads(args.threads or auto_threads())
    try:
        recognizer = load_recognizer(args.checkpoint, args.backend)
        loop = make_latency_loop(recognizer, args.sensing, args.seed, args.avatar)
    except (CheckpointMissing, ProtocolError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    machine = (f"{describe_machine()}, torch {torch.__version__} with {torch.get_num_threads()} threads, "
               f"recognizer backend {recognizer.backend}, MuJoCo EGL")
    results: dict[int, dict] = {}
    all_times: dict[int, dict[str, np.ndarray]] = {}
    per_frame: list[str] = ["people,frame," + ",".join(MODULES) + ",windows_classified,tracks"]
    try:
        for n in tqdm(args.people, desc="latency", unit="scene", disable=args.no_progress):
            times = measure(loop, n, args.frames, args.warmup, args.seed)
            results[n] = summarize_latency(times)
            all_times[n] = times
            for k in range(times["render"].size):
                per_frame.append(f"{n},{k}," + ",".join(f"{times[m][k] * 1000:.3f}" for m in MODULES)
                                 + f",{int(times['classified'][k])},{int(times['tracks'][k])}")
    except ProtocolError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        loop.close()
    table = format_table3(results, machine)
    run = RunFolder(args.out, "latency")
    config = {**vars(args), "machine": machine, "model_version": str(getattr(recognizer, "version", "?"))}
    atomic_write_json(run.config_path, config)
    atomic_write_text(run.path / "latency.csv", "\n".join(per_frame) + "\n")
    atomic_write_json(run.summary_path, {"config": config, "results": {str(n): r for n, r in results.items()}})
    from scenarios.plots import latency_histograms

    latency_histograms(run.path / HISTOGRAMS_NAME, all_times, (*MODULES, "total_no_render", "total"),
                       {**MODULE_TITLES, "total_no_render": "Total without render", "total": "Total with render"},
                       title=f"{args.sensing} sensing, {args.avatar} people, {args.frames} frames per scene")
    atomic_write_text(run.report_path, "# Latency per frame (P3)\n\n```\n" + table + "```\n\n"
                      f"![Per-module latency per frame, one colour per people count]({HISTOGRAMS_NAME})\n")
    print(table)
    print(f"run folder: {run.path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
