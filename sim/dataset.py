"""Build an ``sg-windows/1`` dataset by replaying a pool's recordings through the world's sensors.

    python -m sim.dataset --pool lab --out data/lab.npz

Every (participant, gesture, take) is performed (``sim.motion.gestures.perform``), placed at a
random distance (1.5-3.5 m), bearing, facing angle, lighting (indoor/outdoor, intensity
jitter) and sometimes behind an occluding prop, seen by the head camera's detector and pose
sensor, and cut into 16-frame windows (stride 8) taken only from frames inside the gesture's
stroke phases (plus a small margin); idle recordings use every frame. No RGB is rendered: boxes
come from an 80x60 segmentation render on every second frame (a missed detection zeroes that
frame's confidences) and keypoint visibility from ray casts on every frame. Work is spread
over processes; the output is identical for a given seed whatever the number of workers.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np

# One llvmpipe thread per worker process: the workers already use every core.
os.environ.setdefault("LP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

from sg.skeleton import LAYOUTS, split_wholebody  # noqa: E402
from sg.types import ALL_CLASSES, ORIGINAL_CLASSES  # noqa: E402
from sg.windows import WindowDataset, slice_windows  # noqa: E402

# Prop slots every dataset world has; parked out of sight unless a take draws an occluder.
_DATASET_PROPS = ("table", "pillar", "screen")
_PARKED = (-30.0, 0.0)


@dataclass(frozen=True)
class DatasetConfig:
    """How recordings are placed and cut into windows."""

    distance: tuple[float, float] = (1.5, 3.5)     # metres
    bearing: float = 0.35                          # +- radians (the 640x480 view spans +-27 deg)
    facing_sigma: float = 0.25                     # radians, clipped to +- 2 sigma
    outdoor_fraction: float = 0.5
    light_jitter: float = 0.25
    occluder_fraction: float = 0.25                # takes with a prop between robot and person
    phase_margin_s: float = 0.2
    window: int = 16
    stride: int = 8
    layout: str = "hri53"
    sensing: str = "rendered"
    seg_downscale: int = 8                         # 80x60 segmentation: boxes only decide detection
    detect_every: int = 2                          # run the detector on every 2nd sensed frame (15 Hz)


@dataclass(frozen=True)
class Task:
    """One recording to replay: where it comes from and the seed of its placement."""

    participant: int        # index in the pool (or -1 for a recording file)
    gesture: str
    take: int
    seed: int
    pool: str = "lab"
    path: str = ""          # a recording file instead of a generated performance


_WORLDS: dict = {}


def _world(variant: str, cfg: DatasetConfig):
    from sim.scene import PropSpec
    from sim.world import World, WorldConfig

    key = (variant, cfg.sensing, cfg.seg_downscale, cfg.light_jitter)
    if key not in _WORLDS:
        props = tuple(PropSpec(kind, *_PARKED) for kind in _DATASET_PROPS)
        _WORLDS[key] = World(WorldConfig(variant=variant, props=props, sensing=cfg.sensing, robot_dynamics=False,
                                             max_people=1, seg_downscale=cfg.seg_downscale,
                                             light_jitter=cfg.light_jitter))
    return _WORLDS[key]


def _recording(task: Task):
    if task.path:
        from sim.motion.recording import load_recording
        return load_recording(task.path)
    from sim.motion.gestures import perform
    from sim.motion.participants import make_pool
    return perform(make_pool(task.pool)[task.participant], task.gesture, task.take)


def frame_spans(rec, margin_s: float) -> list[tuple[int, int]]:
    """[start, end) frame ranges to window: stroke phases plus a margin; the whole take for idle."""
    n = int(rec.joints.shape[0])
    if rec.label == "idle" or len(rec.phases) == 0:
        return [(0, n)]
    spans = []
    for start, end in np.asarray(rec.phases, np.float64):
        a = max(0, int(np.floor((start - margin_s) * rec.fps)))
        b = min(n, int(np.ceil((end + margin_s) * rec.fps)) + 1)
        if spans and a <= spans[-1][1]:
            spans[-1] = (spans[-1][0], max(b, spans[-1][1]))
        elif b > a:
            spans.append((a, b))
    return spans


def replay_task(task: Task, cfg: DatasetConfig) -> dict:
    """Replay one recording through the sensors; return its windows (arrays) and provenance."""
    from sim.world import PersonSpec

    rec = _recording(task)
    rng = np.random.default_rng(task.seed)
    variant = "outdoor" if rng.random() < cfg.outdoor_fraction else "indoor"
    world = _world(variant, cfg)
    distance = float(rng.uniform(*cfg.distance))
    bearing = float(rng.uniform(-cfg.bearing, cfg.bearing))
    facing = float(np.clip(rng.normal(0, cfg.facing_sigma), -2 * cfg.facing_sigma, 2 * cfg.facing_sigma))
    person = PersonSpec(rec, distance, bearing, facing)
    world.reset([person], seed=int(rng.integers(2**31)))
    for k in range(len(_DATASET_PROPS)):
        world.move_prop(k, *_PARKED)
    occluder = ""
    if rng.random() < cfg.occluder_fraction:
        k = int(rng.integers(len(_DATASET_PROPS)))
        s = rng.uniform(0.45, 0.7)
        lateral = rng.uniform(-0.35, 0.35)
        x, y = s * distance * np.cos(bearing), s * distance * np.sin(bearing)
        world.move_prop(k, x - lateral * np.sin(bearing), y + lateral * np.cos(bearing), bearing + np.pi / 2)
        occluder = _DATASET_PROPS[k]
    layout = LAYOUTS[cfg.layout]
    spans = frame_spans(rec, cfg.phase_margin_s)
    wanted = np.zeros(int(rec.joints.shape[0]), bool)
    for a, b in spans:
        wanted[a:b] = True
    # World frame j shows recording time j / world fps; step to each wanted frame in order.
    n_frames = int(np.floor(rec.duration * world.config.fps + 1e-6))
    frame_of = np.minimum((np.arange(n_frames) / world.config.fps * rec.fps).round().astype(int), len(wanted) - 1)
    kps, faces, detected = {}, {}, {}
    seen, sensed = False, 0
    for j in range(n_frames):
        if j > 0:
            world.step()
        if not wanted[frame_of[j]]:
            continue
        # A segmentation render costs ~3 ms of CPU; between detections the last decision holds.
        if sensed % cfg.detect_every == 0:
            world.detector.detect(_FrameStub(world.t, world.config.width, world.config.height))
            seen = 0 in world.detector.last_boxes
        sensed += 1
        pose = world.pose_estimator.pose_of(0)
        kp, face = pose.keypoints.copy(), pose.face.copy()
        if not seen:  # no box, no pose: the estimator never ran on this person this frame
            kp[:, 2] = 0.0
            face[2] = 0.0
        kps[j], faces[j], detected[j] = kp, face, seen
    body_w, hands_w, face_w = [], [], []
    for a, b in spans:
        frames = [j for j in range(n_frames) if a <= frame_of[j] < b]
        if len(frames) < cfg.window:
            continue
        kp = np.stack([kps[j] for j in frames])
        body, hands = split_wholebody(kp, layout)
        bw, hw, fw = slice_windows(body, hands, np.stack([faces[j] for j in frames]), cfg.window, cfg.stride)
        body_w.append(bw)
        hands_w.append(hw)
        face_w.append(fw)
    jb = layout.body.num_joints
    return dict(
        body=np.concatenate(body_w) if body_w else np.zeros((0, cfg.window, jb, 3), np.float32),
        hands=np.concatenate(hands_w) if hands_w else np.zeros((0, cfg.window, 42, 3), np.float32),
        face=np.concatenate(face_w) if face_w else np.zeros((0, cfg.window, 3), np.float32),
        label=rec.label, subject=rec.participant,
        clip=f"{rec.participant}/{rec.label}/take{task.take}" if not task.path else Path(task.path).stem,
        placement=dict(distance=distance, bearing=bearing, facing=facing, variant=variant, occluder=occluder),
        detected=float(np.mean(list(detected.values()))) if detected else 0.0,
    )


class _FrameStub:
    """The detector only needs the frame's time and size; the dataset renders no RGB."""

    def __init__(self, t: float, width: int, height: int):
        self.t, self._size = t, (width, height)

    @property
    def size(self) -> tuple[int, int]:
        return self._size


class DatasetBuildError(RuntimeError):
    """One recording could not be replayed; the message names it."""


def _run(args: tuple[Task, DatasetConfig]) -> dict:
    task = args[0]
    try:
        return replay_task(*args)
    except Exception as e:
        where = task.path or f"pool {task.pool} participant {task.participant} gesture {task.gesture} take {task.take}"
        raise DatasetBuildError(f"sim.dataset: {where}: {type(e).__name__}: {e}") from e


def make_tasks(pool: str, classes: tuple[str, ...], takes: int, seed: int, participants: int | None = None) -> list[Task]:
    """One task per (participant, gesture, take) with a per-task seed derived from ``seed``."""
    from sim.motion.participants import make_pool

    n = len(make_pool(pool, participants))
    tasks = []
    for p in range(n):
        for g, gesture in enumerate(classes):
            for take in range(takes):
                s = int(np.random.SeedSequence([seed, p, ALL_CLASSES.index(gesture), take]).generate_state(1)[0])
                tasks.append(Task(p, gesture, take, s, pool))
    return tasks


def build(tasks: list[Task], classes: tuple[str, ...], cfg: DatasetConfig = DatasetConfig(), workers: int = 2,
          progress: bool = True, meta: dict | None = None) -> WindowDataset:
    """Replay every task (in parallel when workers > 1) and assemble the window dataset in task order."""
    from tqdm import tqdm

    jobs = [(t, cfg) for t in tasks]
    t0 = time.perf_counter()
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as ex:
            results = list(tqdm(ex.map(_run, jobs, chunksize=4), total=len(jobs), disable=not progress,
                                desc="recordings", unit="rec"))
    else:
        results = [_run(j) for j in tqdm(jobs, disable=not progress, desc="recordings", unit="rec")]
    elapsed = time.perf_counter() - t0
    results = [r for r in results if len(r["body"])]
    if not results:
        raise ValueError("sim.dataset: no windows were produced (recordings shorter than a window?)")
    for r in results:
        if r["label"] not in classes:
            raise ValueError(f"sim.dataset: recording label {r['label']!r} is not in classes {classes}")
    counts = [len(r["body"]) for r in results]
    label = np.concatenate([np.full(c, classes.index(r["label"]), np.int64) for r, c in zip(results, counts)])
    info = dict(meta or {})
    info.update(
        builder="sim.dataset", config=asdict(cfg), recordings=len(tasks), build_seconds=round(elapsed, 1),
        workers=workers, detected_fraction=float(np.mean([r["detected"] for r in results])),
        windows_per_class={c: int((label == k).sum()) for k, c in enumerate(classes)},
        placements={r["clip"]: r["placement"] for r in results},
    )
    return WindowDataset(
        body=np.concatenate([r["body"] for r in results]),
        hands=np.concatenate([r["hands"] for r in results]),
        face=np.concatenate([r["face"] for r in results]),
        label=label,
        subject=np.concatenate([np.full(c, r["subject"]) for r, c in zip(results, counts)]).astype(str),
        clip=np.concatenate([np.full(c, r["clip"]) for r, c in zip(results, counts)]).astype(str),
        classes=tuple(classes),
        image_size=(640, 480),
        meta=info,
    )


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    p = argparse.ArgumentParser(prog="python -m sim.dataset", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--pool", default="lab", choices=("lab", "adapt", "live"), help="participant pool to perform")
    p.add_argument("--out", type=Path, required=True, help="output .npz (sg-windows/1), written atomically")
    p.add_argument("--classes", default="all", choices=("all", "original"),
                   help="gestures to perform: all 10, or the original 7 (default: all)")
    p.add_argument("--takes", type=int, default=12,
                   help="takes per participant and gesture (default 12: lab pool 9861 windows for 10 classes, 7487 for 7)")
    p.add_argument("--participants", type=int, default=None, help="use only the first N participants of the pool")
    p.add_argument("--recordings", type=Path, default=None,
                   help="instead of generating, replay every sg-recording/1 .npz under this folder")
    p.add_argument("--seed", type=int, default=0, help="placement and sensor-noise seed (same seed, same file)")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), help="worker processes (default 2)")
    p.add_argument("--sensing", default="rendered", choices=("rendered", "ground-truth"),
                   help="rendered: RTMW-like noise and occlusion; ground-truth: exact keypoints, full confidence")
    p.add_argument("--layout", default="hri53", choices=sorted(LAYOUTS), help="skeleton layout of the windows")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    args = p.parse_args(argv)
    if args.takes < 1:
        p.error("--takes must be >= 1")
    classes = ALL_CLASSES if args.classes == "all" else ORIGINAL_CLASSES
    cfg = DatasetConfig(sensing=args.sensing, layout=args.layout)
    if args.recordings is not None:
        files = sorted(args.recordings.rglob("*.npz"))
        if not files:
            p.error(f"--recordings: no .npz files under {args.recordings}")
        tasks = [Task(-1, "", k, int(np.random.SeedSequence([args.seed, k]).generate_state(1)[0]), path=str(f))
                 for k, f in enumerate(files)]
    else:
        tasks = make_tasks(args.pool, classes, args.takes, args.seed, args.participants)
    meta = dict(pool=args.pool, seed=args.seed, takes=args.takes, sensing=args.sensing, command=" ".join(sys.argv))
    ds = build(tasks, classes, cfg, workers=max(1, args.workers), progress=not args.no_progress, meta=meta)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    ds.save(args.out)
    print(f"wrote {args.out}: {len(ds.label)} windows from {len(tasks)} recordings in "
          f"{ds.meta['build_seconds']} s; per class {ds.meta['windows_per_class']}")


if __name__ == "__main__":
    main()
