"""Build an ``sg-windows/1`` dataset by replaying a pool's recordings through the world's sensors.

    python -m sim.dataset --pool lab --out data/lab.npz

Every (participant, gesture, take) is performed (``sim.motion.gestures.perform``) with an idle
lead-in drawn U(0.5, 3.0) s from the task's seed (exact, not jittered: a live trial's person idles
for such a lead-in before the gesture), placed at a random distance (1.5-3.5 m), bearing, facing
angle, lighting (indoor/outdoor, intensity jitter) and sometimes behind an occluding prop, seen by
the head camera's detector and pose sensor, and cut into 16-frame windows (stride 8) over the
WHOLE recording: lead-in, onset, stroke, hold, retraction and tail, what the robot sees.

Label rule (``LABEL_RULE``, also stored in the dataset's meta): a gesture take's *gesture span*
is its ``meta["segments"]`` onset start .. retraction end (a recording file without segments:
each of its stroke ``phases`` widened by ``phase_margin_s`` on both sides). A window is labelled
with the take's gesture when at least half of its frames (8 of 16) lie inside the span, else
``idle`` (the person is idling). Idle takes (and recordings without phases) are idle throughout.

Balance (``IDLE_RULE``): a gesture take's idle windows are subsampled. Transition windows (some
but fewer than half of their frames in the span: the onset and the tail of the retraction) are
always kept; of the windows wholly outside the span (lead-in, tail) ``idle_per_take`` (default
1) are kept, chosen from the task's seed. Idle takes keep every window. The meta records the
resulting counts (``windows_per_class``, ``idle_windows``).

Each (take, label) part has its own clip id: ``lab01/wave/take3`` holds the take's gesture
windows and ``lab01/wave/take3#idle`` its idle windows, so clip-level evaluation stays meaningful.

No RGB is rendered: boxes come from an 80x60 segmentation render on every second frame (a
missed detection zeroes that frame's confidences) and keypoint visibility from ray casts on
every frame. ``--hands`` gives generated takes a finger-less capture rig's hands
(``sim.motion.capture``) and ``--noise-model fitted`` draws the rendered sensor from its fit to
MediaPipe, so a training set can hold what recorded motion looks like (docs/protocols.md, P1c).
Work is spread over processes; the output is identical for a given seed whatever the number of
workers.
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

from sg.core.cli import NameList
from sg.core.skeleton import LAYOUTS, split_wholebody  # noqa: E402
from sg.core.types import ALL_CLASSES, ORIGINAL_CLASSES  # noqa: E402
from sg.recognition.windows import WindowDataset, slice_windows  # noqa: E402
from sim.motion.capture import HAND_SOURCES  # noqa: E402
from sim.motion.participants import POOL_SIZES  # noqa: E402
from sim.motion.styles import HELD_OUT, STYLE_MODES  # noqa: E402
from sim.sensors import NOISE_MODELS, SENSING_MODES, sensing_unavailable  # noqa: E402
from sim.scene import AVATAR_KINDS  # noqa: E402

# The clip id suffix of a gesture take's idle windows (its lead-in, tail and transitions).
IDLE_CLIP_SUFFIX = "#idle"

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
    phase_margin_s: float = 0.2                    # widens a recording file's phases when it has no segments
    idle_per_take: int = 1                         # wholly-idle windows kept per gesture take (see IDLE_RULE)
    lead_in: tuple[float, float] = (0.5, 3.0)      # seconds of idle before a generated take's onset
    window: int = 16
    stride: int = 8
    layout: str = "hri53"
    sensing: str = "rendered"
    noise_model: str = "modelled"                  # rendered sensing: sim.sensors.NOISE_MODELS (modelled or fitted)
    avatar: str = "capsule"                        # sim.scene.AVATAR_KINDS; pixels sensing needs "mesh" people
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
    lead_in_s: float = -1.0  # exact idle lead-in of a generated take (< 0: drawn from the seed, see lead_in_of)
    styles: str = "natural"  # sim.motion.styles.STYLE_MODES: the person's own styles, or the held-out split's
    hands: str = "measured"  # sim.motion.capture.HAND_SOURCES: the generator's hands, or a finger-less rig's


LABEL_RULE = ("gesture span = meta['segments'] onset start .. retraction end (a recording without segments: each "
              "stroke phase widened by phase_margin_s); a window takes the gesture's label when at least half of its "
              "frames lie in the span, else idle; idle takes are idle throughout")
IDLE_RULE = ("from a gesture take: every transition idle window (0 < frames in span < half) is kept, plus "
             "idle_per_take of the windows wholly outside the span, chosen from the task's seed; idle takes keep "
             "every window")


def lead_in_of(task: Task, cfg: "DatasetConfig | None" = None) -> float:
    """The exact lead-in of a generated take: ``task.lead_in_s``, or U(lead_in) from the task's seed."""
    if task.lead_in_s >= 0:
        return float(task.lead_in_s)
    lo, hi = (cfg or DatasetConfig()).lead_in
    return float(np.random.default_rng([task.seed, 1]).uniform(lo, hi))


_WORLDS: dict = {}


def _world(variant: str, cfg: DatasetConfig):
    from sim.scene import PropSpec
    from sim.world import World, WorldConfig

    key = (variant, cfg.sensing, cfg.noise_model, cfg.avatar, cfg.seg_downscale, cfg.light_jitter)
    if key not in _WORLDS:
        props = tuple(PropSpec(kind, *_PARKED) for kind in _DATASET_PROPS)
        _WORLDS[key] = World(WorldConfig(variant=variant, props=props, sensing=cfg.sensing, robot_dynamics=False,
                                             max_people=1, seg_downscale=cfg.seg_downscale,
                                             light_jitter=cfg.light_jitter, noise_model=cfg.noise_model,
                                             avatar=cfg.avatar))
    return _WORLDS[key]


def _recording(task: Task, cfg: DatasetConfig):
    if task.path:
        from sim.motion.recording import load_recording
        return load_recording(task.path)
    from sim.motion.capture import fingerless, pick_hands
    from sim.motion.gestures import perform
    from sim.motion.participants import make_pool
    from sim.motion.styles import restyle
    person = restyle(make_pool(task.pool)[task.participant], task.gesture, task.styles, task.seed)
    rec = perform(person, task.gesture, task.take, lead_in_s=lead_in_of(task, cfg), jitter_lead_in=False)
    return fingerless(rec, pick_hands(task.hands, task.seed))


def gesture_spans(rec, margin_s: float) -> list[tuple[float, float]]:
    """The recording's gesture span(s) in seconds (see ``LABEL_RULE``); empty for idle takes.

    A gesture recording with neither segments nor phases is the gesture throughout."""
    if rec.label == "idle":
        return []
    seg = rec.meta.get("segments") if isinstance(rec.meta, dict) else None
    if isinstance(seg, dict) and "onset" in seg and "retraction" in seg:
        return [(float(seg["onset"][0]), float(seg["retraction"][1]))]
    phases = np.asarray(rec.phases, np.float64).reshape(-1, 2)
    if len(phases) == 0:   # a gesture recording without phases or segments: the whole take is the gesture
        return [(0.0, float("inf"))]
    return [(float(a) - margin_s, float(b) + margin_s) for a, b in phases]


def in_span(times: np.ndarray, spans: list[tuple[float, float]]) -> np.ndarray:
    """Which of ``times`` (seconds) lie inside any [start, end) span."""
    times = np.asarray(times, np.float64)
    mask = np.zeros(times.shape, bool)
    for a, b in spans:
        mask |= (times >= a - 1e-9) & (times < b - 1e-9)
    return mask


def window_labels(frame_in_span: np.ndarray, T: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Per window of ``slice_windows(..., T, stride)``: (is_gesture, frames in span).

    A window is the gesture when at least half of its T frames lie in the span.
    """
    f = int(len(frame_in_span))
    starts = np.arange(0, f - T + 1, stride) if f >= T else np.zeros((0,), np.int64)
    counts = np.array([int(frame_in_span[s:s + T].sum()) for s in starts], np.int64)
    return 2 * counts >= T, counts


def keep_idle(counts: np.ndarray, is_gesture: np.ndarray, T: int, idle_per_take: int, seed: int) -> np.ndarray:
    """The idle windows of a gesture take to keep (``IDLE_RULE``): transitions, plus a few wholly idle."""
    idle = ~is_gesture
    keep = idle & (counts > 0)
    outside = np.flatnonzero(idle & (counts == 0))
    if idle_per_take > 0 and len(outside):
        pick = np.random.default_rng([seed, 2]).choice(outside, size=min(idle_per_take, len(outside)), replace=False)
        keep[pick] = True
    return keep


def replay_task(task: Task, cfg: DatasetConfig) -> dict:
    """Replay one recording through the sensors; return its windows (arrays) and provenance."""
    from sim.world import PersonSpec

    rec = _recording(task, cfg)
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
    fps = world.config.fps
    # World frame j shows recording time j / world fps; every frame is sensed.
    n_frames = int(np.floor(rec.duration * fps + 1e-6))
    spans = gesture_spans(rec, cfg.phase_margin_s)
    frame_in_span = in_span(np.arange(n_frames) / fps, spans)
    stub = _FrameStub(0.0, world.config.width, world.config.height)
    kps, faces, detected = [], [], []
    seen = False
    for j in range(n_frames):
        if j > 0:
            world.step()
        # A segmentation render costs ~3 ms of CPU; between detections the last decision holds.
        if j % cfg.detect_every == 0:
            stub.t = world.t
            seen = len(world.detector.detect(stub)) > 0   # one person in the world: any box is theirs
        pose = world.pose_estimator.pose_of(0)
        kp, face = pose.keypoints.copy(), pose.face.copy()
        if not seen:  # no box, no pose: the estimator never ran on this person this frame
            kp[:, 2] = 0.0
            face[2] = 0.0
        kps.append(kp)
        faces.append(face)
        detected.append(seen)
    jb = layout.body.num_joints
    if n_frames >= cfg.window:
        body, hands = split_wholebody(np.stack(kps), layout)
        bw, hw, fw = slice_windows(body, hands, np.stack(faces), cfg.window, cfg.stride)
    else:
        bw = np.zeros((0, cfg.window, jb, 3), np.float32)
        hw = np.zeros((0, cfg.window, 42, 3), np.float32)
        fw = np.zeros((0, cfg.window, 3), np.float32)
    is_gesture, counts = window_labels(frame_in_span, cfg.window, cfg.stride)
    base = f"{rec.participant}/{rec.label}/take{task.take}" if not task.path else Path(task.path).stem
    if rec.label == "idle":
        keep = np.ones(len(bw), bool)
        labels = np.full(len(bw), "idle", dtype=object)
        source = {"idle_take": int(len(bw))}
    else:
        kept_idle = keep_idle(counts, is_gesture, cfg.window, cfg.idle_per_take, task.seed)
        keep = is_gesture | kept_idle
        labels = np.where(is_gesture, rec.label, "idle").astype(object)
        source = {"transition": int((kept_idle & (counts > 0)).sum()),
                  "lead_in_tail": int((kept_idle & (counts == 0)).sum()),
                  "dropped": int((~is_gesture & ~kept_idle).sum())}
    clips = np.array([base if g or rec.label == "idle" else base + IDLE_CLIP_SUFFIX for g in is_gesture], dtype=object)
    return dict(
        body=bw[keep], hands=hw[keep], face=fw[keep], labels=labels[keep].astype(str), clips=clips[keep].astype(str),
        label=rec.label, subject=rec.participant, clip=base, idle_source=source,
        lead_in_s=(lead_in_of(task, cfg) if not task.path else None),
        placement=dict(distance=distance, bearing=bearing, facing=facing, variant=variant, occluder=occluder),
        detected=float(np.mean(detected)) if detected else 0.0,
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


def make_tasks(pool: str, classes: tuple[str, ...], takes: int, seed: int, participants: int | None = None,
               styles: str = "natural", hands: str = "measured") -> list[Task]:
    """One task per (participant, gesture, take) with a per-task seed derived from ``seed``."""
    from sim.motion.participants import make_pool

    n = len(make_pool(pool, participants))
    tasks = []
    for p in range(n):
        for g, gesture in enumerate(classes):
            for take in range(takes):
                s = int(np.random.SeedSequence([seed, p, ALL_CLASSES.index(gesture), take]).generate_state(1)[0])
                tasks.append(Task(p, gesture, take, s, pool, styles=styles, hands=hands))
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
        for name in sorted(set(r["labels"].tolist()) | {r["label"]}):
            if name not in classes:
                raise ValueError(f"sim.dataset: recording {r['clip']}: label {name!r} is not in classes {classes}")
    counts = [len(r["body"]) for r in results]
    label = np.concatenate([np.array([classes.index(x) for x in r["labels"]], np.int64) for r in results])
    clip = np.concatenate([r["clips"] for r in results]).astype(str)
    idle_windows = {key: int(sum(r["idle_source"].get(key, 0) for r in results))
                    for key in ("idle_take", "transition", "lead_in_tail", "dropped")}
    info = dict(meta or {})
    info.update(
        builder="sim.dataset", config=asdict(cfg), recordings=len(tasks), build_seconds=round(elapsed, 1),
        workers=workers, detected_fraction=float(np.mean([r["detected"] for r in results])),
        cut="whole recordings", label_rule=LABEL_RULE, idle_rule=IDLE_RULE,
        windows_per_class={c: int((label == k).sum()) for k, c in enumerate(classes)},
        idle_windows=idle_windows, clips=int(len(np.unique(clip))),
        placements={r["clip"]: dict(r["placement"], lead_in_s=r["lead_in_s"]) for r in results},
    )
    return WindowDataset(
        body=np.concatenate([r["body"] for r in results]),
        hands=np.concatenate([r["hands"] for r in results]),
        face=np.concatenate([r["face"] for r in results]),
        label=label,
        subject=np.concatenate([np.full(c, r["subject"]) for r, c in zip(results, counts)]).astype(str),
        clip=clip,
        classes=tuple(classes),
        image_size=(640, 480),
        meta=info,
    )


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Every option's default in its help; the description keeps its own line breaks."""


def build_parser() -> argparse.ArgumentParser:
    """The ``python -m sim.dataset`` argument parser."""
    p = argparse.ArgumentParser(prog="python -m sim.dataset", formatter_class=_HelpFormatter,
                                description=__doc__ + "\nThe sg-windows/1 format: docs/architecture.md; the pools: "
                                            "docs/protocols.md.\n")
    p.add_argument("--pool", default="lab", choices=tuple(POOL_SIZES), help="participant pool to perform")
    p.add_argument("--out", type=Path, required=True, default=argparse.SUPPRESS,
                   help="output .npz (sg-windows/1), written atomically")
    p.add_argument("--classes", nargs="+", action=NameList, default=["all"], metavar="NAME",
                   help="gestures to perform, space- or comma-separated, or a count N for the first N of the "
                        "vocabulary; 'all' is all 10, 'original' the original 7")
    p.add_argument("--takes", type=int, default=12, help="takes per participant and gesture")
    p.add_argument("--participants", type=int, default=None,
                   help="use only the first N participants of the pool; unset: all of them")
    p.add_argument("--recordings", type=Path, default=None,
                   help="instead of generating, replay every sg-recording/1 .npz under this folder; unset: generate")
    p.add_argument("--seed", type=int, default=0, help="placement and sensor-noise seed (same seed, same file)")
    p.add_argument("--workers", type=int, default=0,
                   help="worker processes (0: one per CPU core); the output does not depend on it")
    p.add_argument("--sensing", default="rendered", choices=SENSING_MODES,
                   help="rendered: RTMW-like noise and occlusion; ground-truth: exact keypoints, full confidence; "
                        "pixels: MediaPipe Holistic on the rendered RGB (needs the pixels extra)")
    p.add_argument("--noise-model", default="modelled", choices=NOISE_MODELS,
                   help="rendered sensing: modelled (hand-set RTMW-like noise) or fitted (drawn from the fit to "
                        "MediaPipe on mesh people, python -m sim.calibrate)")
    p.add_argument("--avatar", default="capsule", choices=AVATAR_KINDS,
                   help="what the head camera draws of people: capsules, or skinned MakeHuman people (what "
                        "--sensing pixels needs: a pose estimator does not take capsules for people, docs/sensing.md)")
    p.add_argument("--styles", default="natural", choices=STYLE_MODES,
                   help="natural: each person's own gesture styles; without-held-out: never a style of "
                        "sim.motion.styles.HELD_OUT (a training set); held-out: every styled gesture in its held-out "
                        "style (a test set of motion the training set never showed); any: every take in a style drawn "
                        "from all of the gesture's styles (a training set that covers them all)")
    p.add_argument("--hands", default="measured", choices=HAND_SOURCES,
                   help="measured: the generator's articulated hands; forearm / hand-frame: both hands replaced by the "
                        "relaxed template, as a finger-less motion-capture rig records them (sim.motion.capture); "
                        "mixed: one of the three per take, drawn from its seed")
    p.add_argument("--layout", default="hri53", choices=sorted(LAYOUTS), help="skeleton layout of the windows")
    p.add_argument("--idle-per-take", type=int, default=DatasetConfig.idle_per_take,
                   help="windows wholly outside a gesture take's span kept as idle (transitions are always kept)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _classes(names: list[str]) -> tuple[str, ...]:
    """The --classes list: 'all', 'original', a count N, or class names (kept in vocabulary order)."""
    if names in (["all"], ["original"]):
        return ALL_CLASSES if names == ["all"] else ORIGINAL_CLASSES
    if len(names) == 1 and names[0].isdigit():
        return ALL_CLASSES[:int(names[0])]
    return tuple(c for c in ALL_CLASSES if c in names) + tuple(n for n in names if n not in ALL_CLASSES)


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    p = build_parser()
    args = p.parse_args(argv)
    if args.takes < 1:
        p.error("--takes must be >= 1")
    reason = sensing_unavailable(args.sensing)
    if reason:
        p.error(f"--{reason}")
    if args.idle_per_take < 0:
        p.error("--idle-per-take must be >= 0")
    if args.workers < 0:
        p.error("--workers must be >= 0 (0: one per CPU core)")
    classes = _classes(args.classes)
    unknown = [c for c in classes if c not in ALL_CLASSES]
    if unknown or not classes:
        p.error(f"--classes: unknown {unknown or 'empty list'}; known: {', '.join(ALL_CLASSES)} (or all, original, N)")
    if "idle" not in classes:
        p.error("--classes must include idle: windows outside a gesture are labelled idle")
    cfg = DatasetConfig(sensing=args.sensing, layout=args.layout, idle_per_take=args.idle_per_take,
                        noise_model=args.noise_model, avatar=args.avatar)
    if args.recordings is not None and (args.styles != "natural" or args.hands != "measured"):
        p.error("--styles and --hands change generated takes; recording files (--recordings) keep the motion they "
                "hold")
    if args.recordings is not None:
        files = sorted(args.recordings.rglob("*.npz"))
        if not files:
            p.error(f"--recordings: no .npz files under {args.recordings}")
        tasks = [Task(-1, "", k, int(np.random.SeedSequence([args.seed, k]).generate_state(1)[0]), path=str(f))
                 for k, f in enumerate(files)]
    else:
        tasks = make_tasks(args.pool, classes, args.takes, args.seed, args.participants, styles=args.styles,
                           hands=args.hands)
    meta = dict(pool=args.pool, seed=args.seed, takes=args.takes, sensing=args.sensing, noise_model=args.noise_model,
                avatar=args.avatar, command=" ".join(sys.argv))
    if args.styles != "natural":
        meta.update(styles=args.styles, held_out_styles=HELD_OUT)
    if args.hands != "measured":
        meta.update(hands=args.hands)
    ds = build(tasks, classes, cfg, workers=args.workers or os.cpu_count() or 1, progress=not args.no_progress,
               meta=meta)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    ds.save(args.out)
    print(f"wrote {args.out}: {len(ds.label)} windows from {len(tasks)} recordings in "
          f"{ds.meta['build_seconds']} s; per class {ds.meta['windows_per_class']}; idle windows by source "
          f"{ds.meta['idle_windows']}")


if __name__ == "__main__":
    main()
