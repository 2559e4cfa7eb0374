"""Perception traces: what the controller saw, frame by frame, in full-mode greeter trials.

A trace file (``.npz``, ``format = "sg-traces/2"``) holds one participant pool's trials, each
recorded in full mode (the robot's loop, ``sg.runtime.loop.GreeterLoop``, in the MuJoCo world) with a
policy that never acts, so the fast mode of ``SocioGesture/Greeter-v0`` can replay them to the
G1 backend and simulate the robot's own motion.

Per frame (F frames, trials concatenated; times on each trial's own clock, 0 at its start):
``trial`` int32 (which trial), ``t`` seconds, ``visible`` bool (the target person is tracked),
``has_pred`` bool, ``fused`` / ``body`` / ``hand`` (F, K) float32 latest prediction, ``u`` and
``u_terms`` (F, 3), ``pred_t`` seconds (time of the latest prediction, nan before the first),
``confident`` int32 (class index of perception's latest confident label, -1 for none),
``face_present`` bool (perception's face EMA after hysteresis), ``face_score`` float32 (that
EMA value, so other hysteresis thresholds can be replayed exactly), ``distance`` float32 perceived metres (nan when
unknown), ``true_distance`` float32 ground-truth metres, ``xyxy`` (F, 4) box pixels,
``last_seen`` seconds (when the target's track last matched a detection),
``track_id`` int32 (-1 when not visible), ``in_stroke`` bool (ground truth: the gesture stroke).
Per trial (N): ``start`` int64 first frame, ``length`` int64, ``gesture``, ``participant`` str,
``take`` int64, ``facing`` float32 radians (0 = facing the robot), ``distance0`` float32,
``stroke`` (N, 2) seconds, ``onset`` and ``end`` seconds (the gesture begins to move; it is
over), ``duration`` (recording length, seconds); trial times are float64.
Scalars: ``classes``, ``fps``, ``pool``, ``image_size`` (width, height), ``meta`` JSON with at
least ``window`` and ``stride`` (the recognizer's, frames) and ``hfov_rad`` (the camera's
horizontal field of view, which the robot's bearings are computed with).

``python -m scenarios.env.traces --pool lab --out data/traces/lab.npz`` records one.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from sg.core.assets import DEFAULT_CHECKPOINT
from sg.core.cli import NameList, make_parser
from sg.core.io import atomic_output, read_npz_member

FORMAT = "sg-traces/2"


class TraceError(ValueError):
    """A trace file is missing, malformed or inconsistent."""


@dataclass(frozen=True)
class TraceSet:
    """All recorded trials of one pool (see the module docstring for every field)."""

    classes: tuple[str, ...]
    fps: float
    pool: str
    frames: dict[str, np.ndarray]   # per-frame arrays, keys FRAME_FIELDS
    trials: dict[str, np.ndarray]   # per-trial arrays, keys TRIAL_FIELDS
    image_size: tuple[int, int] = (640, 480)
    meta: dict = field(default_factory=dict)

    @property
    def num_trials(self) -> int:
        """Number of recorded trials."""
        return int(self.trials["start"].shape[0])

    @property
    def num_frames(self) -> int:
        """Number of frames over all trials."""
        return int(self.frames["t"].shape[0])

    def trial_frames(self, index: int) -> dict[str, np.ndarray]:
        """The per-frame arrays of one trial (views; do not modify)."""
        s = int(self.trials["start"][index])
        n = int(self.trials["length"][index])
        return {k: v[s:s + n] for k, v in self.frames.items()}

    def save(self, path: str | os.PathLike) -> Path:
        """Write atomically as ``sg-traces/2``."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        payload = {f"frame_{k}": v for k, v in self.frames.items()}
        payload.update({f"trial_{k}": v for k, v in self.trials.items()})
        payload.update(
            format=np.array(FORMAT), classes=np.array(self.classes), fps=np.array(self.fps),
            pool=np.array(self.pool), image_size=np.array(self.image_size, np.int64),
            meta=np.array(json.dumps(self.meta, sort_keys=True)),
        )
        with atomic_output(path, suffix=".tmp.npz") as tmp:
            np.savez_compressed(tmp, **payload)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "TraceSet":
        """Read and validate a trace file; raises ``TraceError`` naming the file and field."""
        path = Path(path)
        if not path.is_file():
            raise TraceError(f"{path}: no such trace file (record one with "
                             f"`python -m scenarios.env.traces --pool lab --out {path}`)")
        try:
            z = np.load(path, allow_pickle=False)
        except Exception as exc:  # a truncated or foreign file: name it instead of a zip trace
            raise TraceError(f"{path}: not a readable .npz trace file ({exc})") from None
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise TraceError(f"{path}: not a readable .npz trace file (it holds a single .npy array)")
        scalars = ("format", "classes", "fps", "pool", "image_size", "meta")
        with z:
            for key in scalars:
                if key not in z.files:
                    raise TraceError(f"{path}: missing field {key!r}")
            known = set(scalars) | {f"frame_{k}" for k in FRAME_FIELDS} | {f"trial_{k}" for k in TRIAL_FIELDS}
            data = {k: _member(z, k, path) for k in z.files if k in known}
        if str(data["format"]) != FORMAT:
            raise TraceError(f"{path}: field 'format' is {str(data['format'])!r}, expected {FORMAT!r} "
                             f"(record it again with `python -m scenarios.env.traces --out {path}`)")
        for key, ndim, kinds, what in (("classes", 1, "U", "a list of class names"), ("fps", 0, "fiu", "a number"),
                                       ("pool", 0, "U", "a string"), ("meta", 0, "U", "a JSON string"),
                                       ("image_size", 1, "iu", "(width, height) integers")):
            a = data[key]
            if a.ndim != ndim or a.dtype.kind not in kinds or (key == "image_size" and a.shape != (2,)):
                raise TraceError(f"{path}: field {key!r} must be {what}, got dtype {a.dtype} shape {a.shape}")
        try:
            meta = json.loads(str(data["meta"]))
        except (ValueError, RecursionError) as exc:  # bad JSON, integers of over 4300 digits, absurd nesting
            reason = exc if isinstance(exc, ValueError) else "nested too deeply"
            raise TraceError(f"{path}: field 'meta' is not JSON ({reason})") from None
        if not isinstance(meta, dict):
            raise TraceError(f"{path}: field 'meta' must be a JSON object, got {type(meta).__name__}")
        traces = cls(
            classes=tuple(str(c) for c in data["classes"].tolist()),
            fps=float(data["fps"]),
            pool=str(data["pool"]),
            frames={k: data[f"frame_{k}"] for k in FRAME_FIELDS if f"frame_{k}" in data},
            trials={k: data[f"trial_{k}"] for k in TRIAL_FIELDS if f"trial_{k}" in data},
            image_size=tuple(int(v) for v in data["image_size"].tolist()),
            meta=meta,
        )
        validate(traces, source=str(path))
        return traces


def _member(z: np.lib.npyio.NpzFile, name: str, path: Path) -> np.ndarray:
    return read_npz_member(z, name, lambda field, problem: TraceError(f"{path}: field {field!r} {problem}"))

def _positive_number(value) -> bool:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(value) and value > 0
    except OverflowError:  # an integer too large for a float
        return False


# name -> (dtype kind, trailing shape; "K" = number of classes)
FRAME_FIELDS: dict[str, tuple[str, tuple]] = {
    "trial": ("i", ()), "t": ("f", ()), "visible": ("b", ()), "has_pred": ("b", ()),
    "fused": ("f", ("K",)), "body": ("f", ("K",)), "hand": ("f", ("K",)),
    "u": ("f", ()), "u_terms": ("f", (3,)), "pred_t": ("f", ()), "confident": ("i", ()),
    "face_present": ("b", ()), "face_score": ("f", ()),
    "distance": ("f", ()), "true_distance": ("f", ()), "xyxy": ("f", (4,)), "last_seen": ("f", ()),
    "track_id": ("i", ()), "in_stroke": ("b", ()),
}
TRIAL_FIELDS: dict[str, tuple[str, tuple]] = {
    "start": ("i", ()), "length": ("i", ()), "gesture": ("U", ()), "participant": ("U", ()),
    "take": ("i", ()), "facing": ("f", ()), "distance0": ("f", ()), "stroke": ("f", (2,)),
    "onset": ("f", ()), "end": ("f", ()), "duration": ("f", ()),
}
META_FIELDS = ("window", "stride", "hfov_rad")


def validate(traces: TraceSet, source: str = "<traces>") -> None:
    """Check shapes, dtypes, value ranges and trial bookkeeping; raise ``TraceError``."""
    k = len(traces.classes)
    if k < 2:
        raise TraceError(f"{source}: field 'classes' needs at least 2 classes, got {traces.classes}")
    if not (np.isfinite(traces.fps) and 1.0 <= traces.fps <= 1000.0):
        raise TraceError(f"{source}: field 'fps' must be in [1, 1000], got {traces.fps}")
    for group, spec, arrays in (("frame", FRAME_FIELDS, traces.frames), ("trial", TRIAL_FIELDS, traces.trials)):
        length = None
        for name, (kind, tail) in spec.items():
            if name not in arrays:
                raise TraceError(f"{source}: missing field '{group}_{name}'")
            a = arrays[name]
            want = tuple(k if d == "K" else d for d in tail)
            ok_kind = a.dtype.kind == kind or (kind == "i" and a.dtype.kind == "u")
            if not ok_kind or a.ndim != 1 + len(want) or a.shape[1:] != want:
                raise TraceError(f"{source}: field '{group}_{name}' has dtype {a.dtype} shape {a.shape}, "
                                 f"expected kind {kind!r} and shape (n, {', '.join(map(str, want))})")
            if length is None:
                length = a.shape[0]
            elif a.shape[0] != length:
                raise TraceError(f"{source}: field '{group}_{name}' has {a.shape[0]} rows, expected {length}")
    f, tr = traces.frames, traces.trials
    for name in ("fused", "body", "hand", "u", "u_terms"):
        a = f[name]
        if not np.all(np.isfinite(a)) or a.min(initial=0) < -1e-6 or a.max(initial=0) > 1 + 1e-6:
            raise TraceError(f"{source}: field 'frame_{name}' must hold finite values in [0, 1]")
    if not np.all(np.isfinite(f["true_distance"])) or f["true_distance"].min(initial=1) < 0:
        raise TraceError(f"{source}: field 'frame_true_distance' must be finite and >= 0")
    timed = (("frame", f, ("t",)), ("trial", tr, ("facing", "distance0", "stroke", "onset", "end", "duration")))
    for group, arrays, names in timed:
        for name in names:
            if not np.all(np.isfinite(arrays[name])):
                raise TraceError(f"{source}: field '{group}_{name}' must hold finite values")
    n_frames = f["t"].shape[0]
    # int64 bookkeeping (a uint64 column would turn the sums into floats); negative starts catch wrapped sums
    start, length = tr["start"].astype(np.int64), tr["length"].astype(np.int64)
    ends = start + length
    if start.shape[0] == 0:
        raise TraceError(f"{source}: the file holds no trials")
    if (np.any(length < 1) or np.any(start < 0) or start[0] != 0 or np.any(start[1:] != ends[:-1])
            or ends[-1] != n_frames):
        raise TraceError(f"{source}: fields 'trial_start'/'trial_length' do not tile the {n_frames} frames")
    expected_trial = np.repeat(np.arange(start.shape[0]), length)
    if not np.array_equal(f["trial"], expected_trial):
        raise TraceError(f"{source}: field 'frame_trial' disagrees with 'trial_start'/'trial_length'")
    unknown = sorted(set(tr["gesture"].tolist()) - set(traces.classes))
    if unknown:
        raise TraceError(f"{source}: field 'trial_gesture' holds classes {unknown} not in 'classes'")
    for name in META_FIELDS:
        value = traces.meta.get(name)
        if not _positive_number(value):
            raise TraceError(f"{source}: field 'meta.{name}' must be a positive number, got {value!r}")
    if len(traces.image_size) != 2 or min(traces.image_size) <= 0:
        raise TraceError(f"{source}: field 'image_size' must be a positive (width, height), got {traces.image_size}")


class TraceBuilder:
    """Accumulates recorded trials frame by frame and builds a ``TraceSet``."""

    def __init__(self, classes: tuple[str, ...], fps: float, pool: str,
                 image_size: tuple[int, int] = (640, 480), meta: dict | None = None):
        self.classes, self.fps, self.pool = tuple(classes), float(fps), pool
        self.image_size, self.meta = tuple(image_size), dict(meta or {})
        self._frames: dict[str, list] = {k: [] for k in FRAME_FIELDS}
        self._trials: dict[str, list] = {k: [] for k in TRIAL_FIELDS}
        self._open: list[dict] = []

    def begin_trial(self, *, gesture: str, participant: str, take: int, facing: float,
                    distance0: float, stroke: tuple[float, float], onset: float, end: float,
                    duration: float) -> None:
        """Start a new trial; frames added next belong to it."""
        self._close_trial()
        self._trials["gesture"].append(gesture)
        self._trials["participant"].append(participant)
        self._trials["take"].append(int(take))
        self._trials["facing"].append(float(facing))
        self._trials["distance0"].append(float(distance0))
        self._trials["stroke"].append(np.asarray(stroke, np.float64))
        self._trials["onset"].append(float(onset))
        self._trials["end"].append(float(end))
        self._trials["duration"].append(float(duration))
        self._trials["start"].append(len(self._frames["t"]))
        self._open = [None]

    def add_frame(self, **values) -> None:
        """Append one frame; ``values`` holds every FRAME_FIELDS name except ``trial``."""
        if not self._open:
            raise RuntimeError("begin_trial() before add_frame()")
        values["trial"] = len(self._trials["start"]) - 1
        missing = set(FRAME_FIELDS) - set(values)
        if missing:
            raise KeyError(f"add_frame: missing fields {sorted(missing)}")
        for name in FRAME_FIELDS:
            self._frames[name].append(values[name])

    def _close_trial(self) -> None:
        if self._open:
            self._trials["length"].append(len(self._frames["t"]) - self._trials["start"][-1])
            self._open = []

    def build(self) -> TraceSet:
        """Finish the open trial and return the validated trace set."""
        self._close_trial()
        dtypes = {"i": np.int64, "f": np.float32, "b": bool}
        k = len(self.classes)
        frames = {}
        for name, (kind, tail) in FRAME_FIELDS.items():
            shape = tuple(k if d == "K" else d for d in tail)
            rows = self._frames[name]
            frames[name] = (np.asarray(rows, dtypes[kind]).reshape((len(rows),) + shape)
                            if rows else np.zeros((0,) + shape, dtypes[kind]))
        frames["trial"] = frames["trial"].astype(np.int32)
        for name in ("track_id", "confident"):
            frames[name] = frames[name].astype(np.int32)
        trials = {}
        for name, (kind, tail) in TRIAL_FIELDS.items():
            rows = self._trials[name]
            if kind == "U":
                trials[name] = np.asarray(rows, dtype=str) if rows else np.zeros((0,), "U1")
            else:
                # Trial times stay float64, as the trial's own timing rules compare them.
                dtype = np.float64 if kind == "f" else dtypes[kind]
                trials[name] = np.asarray(rows, dtype).reshape((len(rows),) + tail)
        traces = TraceSet(self.classes, self.fps, self.pool, frames, trials, self.image_size, self.meta)
        validate(traces, source=f"<{self.pool} traces>")
        return traces


def synthetic_traces(classes: tuple[str, ...], gestures: tuple[str, ...] | None = None,
                     participants: int = 2, takes: int = 1, seed: int = 0, fps: float = 30.0,
                     confidence: tuple[float, float] = (0.45, 0.98), pool: str = "synthetic") -> TraceSet:
    """Traces from a simple generative model of the recognizer, for tests (not a measurement).

    Each trial: 1 s idle lead-in, a 2 s stroke (the whole gesture), 1 s tail, recorded 6.5 s; a
    window every 8 frames whose fused probabilities peak on the gesture (inside the stroke, with a
    peak drawn uniformly from ``confidence``) or on ``idle`` (outside); the face turns present
    after ~0.5 s. The camera is the G1 backend's default (a D435 at 640x480).
    """
    from sg.hardware.g1 import G1RobotConfig

    rng = np.random.default_rng(seed)
    gestures = tuple(gestures or classes)
    k = len(classes)
    idle = classes.index("idle") if "idle" in classes else 0
    builder = TraceBuilder(classes, fps, pool, meta={"generator": "synthetic_traces", "seed": seed, "window": 16,
                                                     "stride": 8, "hfov_rad": G1RobotConfig().camera.hfov_rad})
    lead, stroke_s, tail, record_s = 1.0, 2.0, 1.0, 6.5
    for person in range(participants):
        for gesture in gestures:
            for take in range(takes):
                d0 = float(rng.uniform(2.0, 2.5))
                peak = float(rng.uniform(*confidence))
                builder.begin_trial(gesture=gesture, participant=f"S{person:02d}", take=take, facing=0.0,
                                    distance0=d0, stroke=(lead, lead + stroke_s), onset=lead, end=lead + stroke_s,
                                    duration=lead + stroke_s + tail)
                g = classes.index(gesture)
                face_ema, pred, pred_t = 0.0, None, math.nan
                for i in range(int(record_s * fps)):
                    t = i / fps
                    if i >= 15 and (i - 15) % 8 == 0:
                        centre = t - 7.5 / fps
                        top, p_top = (g, peak) if lead <= centre <= lead + stroke_s else (idle, 0.9)
                        noise = rng.dirichlet(np.ones(k))
                        fused = (1 - p_top) * noise
                        fused[top] += p_top
                        body = 0.8 * fused + 0.2 * rng.dirichlet(np.ones(k))
                        hand = 0.8 * fused + 0.2 * rng.dirichlet(np.ones(k))
                        ent = float(-(fused * np.log(fused + 1e-12)).sum() / np.log(k))
                        terms = (ent, 0.1, 0.1)
                        pred = (fused, body, hand, 0.5 * ent + 0.3 * 0.1 + 0.2 * 0.1, terms)
                        pred_t = t
                    face_ema += (1 - math.exp(-1 / fps / 0.2)) * (0.95 - face_ema)
                    builder.add_frame(
                        t=t, visible=True, has_pred=pred is not None,
                        fused=pred[0] if pred else np.zeros(k), body=pred[1] if pred else np.zeros(k),
                        hand=pred[2] if pred else np.zeros(k), u=pred[3] if pred else 0.0,
                        u_terms=pred[4] if pred else (0.0, 0.0, 0.0), pred_t=pred_t,
                        confident=int(np.argmax(pred[0])) if pred and pred[0].max() >= 0.7 else -1,
                        face_present=face_ema > 0.6, face_score=face_ema,
                        distance=d0 + float(rng.normal(0, 0.03)), true_distance=d0,
                        xyxy=(280.0, 100.0, 360.0, 400.0), last_seen=t, track_id=1,
                        in_stroke=lead <= t <= lead + stroke_s,
                    )
    return builder.build()


# --- recording from full mode ------------------------------------------------------------------

class TraceRecorder:
    """Watches the loop of a full-mode session: one FRAME_FIELDS row per pass (the target person only)."""

    def __init__(self, session):
        self.session = session
        self.classes = tuple(session.backend.classes)
        self.frames: list[dict] = []

    def on_step(self, step) -> None:
        """Record what the loop perceived, and the ground truth before the world moves on."""
        k = len(self.classes)
        info = self.session.trial.info
        out = step.output
        p = next((q for q in out.people if q.track_id == out.target), None)
        values = dict(t=step.t, true_distance=self.session.backend.person_distance(0),
                      in_stroke=info.stroke[0] <= step.t <= info.stroke[1])
        if p is None:
            self.frames.append(values | dict(
                visible=False, has_pred=False, fused=np.zeros(k), body=np.zeros(k), hand=np.zeros(k), u=0.0,
                u_terms=(0.0, 0.0, 0.0), pred_t=math.nan, confident=-1, face_present=False, face_score=0.0,
                distance=math.nan, xyxy=np.zeros(4), last_seen=math.nan, track_id=-1))
            return
        pred = p.prediction
        self.frames.append(values | dict(
            visible=True, has_pred=pred is not None,
            fused=pred.fused if pred else np.zeros(k), body=pred.body if pred else np.zeros(k),
            hand=pred.hand if pred else np.zeros(k), u=pred.u if pred else 0.0,
            u_terms=pred.u_terms if pred else (0.0, 0.0, 0.0), pred_t=pred.t if pred else math.nan,
            confident=self.classes.index(p.confident_label) if p.confident_label in self.classes else -1,
            face_present=p.face_present, face_score=p.face_score, distance=p.distance, xyxy=p.xyxy,
            last_seen=p.last_seen, track_id=p.track_id))


def record_trial(session, index: int) -> tuple[dict, list[dict]]:
    """Run trial ``index`` with a policy that never acts; (trial fields, frame values)."""
    from scenarios.env.session import AgentPolicy

    recorder = TraceRecorder(session)
    info = session.begin(index, np.random.default_rng(index), AgentPolicy(), observers=[recorder])
    while not session.trial.ended:
        session.tick()
    trial = dict(gesture=info.gesture, participant=info.participant, take=info.take, facing=info.facing,
                 distance0=info.distance0, stroke=info.stroke, onset=info.onset, end=info.end,
                 duration=info.duration)
    return trial, recorder.frames


_WORKER: dict = {}


def _worker_init(config_dict: dict, threads: int) -> None:
    import torch

    from scenarios.env.live import FullModeConfig, LiveWorld
    from scenarios.env.session import Session

    torch.set_num_threads(threads)
    config_dict = dict(config_dict, gestures=tuple(config_dict["gestures"]))
    _WORKER["session"] = Session(LiveWorld(FullModeConfig(**config_dict)))


def _worker_trial(index: int) -> tuple[int, dict, list[dict]]:
    trial, frames = record_trial(_WORKER["session"], index)
    return index, trial, frames


def recorded_pool(config) -> str:
    """The pool a trace set is of: the config's, or for a recording folder the pool its manifest names.

    A folder that ``sim.motion build --pool live`` wrote is still the live pool, so ``scenarios.tune``
    refuses it as it refuses live traces; a folder without a manifest is "recordings".
    """
    if config.recordings is None:
        return config.pool
    manifest = Path(config.recordings) / "manifest.json"
    try:
        pool = json.loads(manifest.read_text(encoding="utf-8")).get("pool")
    except (OSError, ValueError, AttributeError):
        pool = None
    return pool if isinstance(pool, str) and pool else "recordings"


def record_traces(config, workers: int = 1, progress: bool = True, recognizer=None) -> TraceSet:
    """Record every trial of ``config`` (a ``FullModeConfig``) in full mode; trial order is fixed."""
    from tqdm import tqdm

    from scenarios.env.live import LiveWorld
    from scenarios.env.session import Session

    started = time.time()
    session = Session(LiveWorld(config, recognizer))
    backend = session.backend
    meta = {"generator": "scenarios.env.traces", "config": asdict(config) | {"gestures": list(config.gestures)},
            "model_version": str(getattr(backend.recognizer, "version", "")), "window": backend.window,
            "stride": backend.stride, "hfov_rad": backend.robot.config.camera.hfov_rad, "sensing": config.sensing}
    pool = recorded_pool(config)
    builder = TraceBuilder(backend.classes, backend.fps, pool, backend.image_size, meta)
    results: dict[int, tuple[dict, list[dict]]] = {}
    bar = tqdm(total=backend.num_trials, desc=f"recording {pool} traces", unit="trial", disable=not progress)
    if workers <= 1 or recognizer is not None:
        for i in range(backend.num_trials):
            results[i] = record_trial(session, i)
            bar.update()
    else:
        backend.close()
        cfg = asdict(config) | {"gestures": list(config.gestures)}
        with ProcessPoolExecutor(workers, initializer=_worker_init, initargs=(cfg, 1)) as pool:
            for i, trial, frames in pool.map(_worker_trial, range(backend.num_trials)):
                results[i] = (trial, frames)
                bar.update()
    bar.close()
    backend.close()
    for i in range(len(results)):
        trial, frames = results[i]
        builder.begin_trial(**trial)
        for values in frames:
            builder.add_frame(**values)
    builder.meta["wall_s"] = round(time.time() - started, 1)
    return builder.build()


def build_parser() -> argparse.ArgumentParser:
    """The CLI of ``python -m scenarios.env.traces``."""
    from sg.core.types import ALL_CLASSES

    p = make_parser("python -m scenarios.env.traces", "Record perception traces for the fast mode of SocioGesture/Greeter-v0: every trial of a "
                    "participant pool (participants x gestures x takes, placed as scenarios.greeter places them) "
                    "runs in the MuJoCo world through the robot's loop with a policy that never acts, and "
                    "what the controller saw each frame is written to one sg-traces/2 .npz file "
                    "(format: docs/architecture.md, \"Perception traces\").")
    p.add_argument("--pool", choices=("lab", "adapt", "live"), default="lab",
                   help="participant pool (tune on lab and adapt; keep live for judging the tuned policy)")
    p.add_argument("--out", required=True, help="output .npz file, e.g. data/traces/lab.npz (written atomically)")
    p.add_argument("--participants", type=int, default=None,
                   help="use the first N participants of the pool (unset: all of them)")
    p.add_argument("--gestures", nargs="+", action=NameList, default=list(ALL_CLASSES), metavar="NAME",
                   help="gestures to record, space- or comma-separated")
    p.add_argument("--takes", type=int, default=1, help="takes per gesture per participant")
    p.add_argument("--recordings", metavar="DIR", default=None,
                   help="one trial per sg-recording/1 file under DIR (subfolders included), as scenarios.greeter "
                        "--recordings plays them, instead of the pool (e.g. a `sim.motion build --hands forearm` folder); "
                        "unset: the pool's trials")
    p.add_argument("--seed", type=int, default=0, help="trial seed (placement, sensor noise), as scenarios.greeter --seed")
    from sim.sensors import SENSING_MODES   # here, so that reading traces does not import the simulator

    p.add_argument("--sensing", choices=SENSING_MODES, default="rendered",
                   help="rendered camera perception, exact keypoints (separates recognizer from perception errors), "
                        "or MediaPipe Holistic on the pixels")
    p.add_argument("--checkpoint", default=DEFAULT_CHECKPOINT, help="recognizer checkpoint")
    p.add_argument("--workers", type=int, default=0,
                   help="worker processes (0: one per CPU core); the output does not depend on it")
    p.add_argument("--threads", type=int, default=0,
                   help="torch CPU threads of a single worker (0: automatic, 1 when other processes already fill "
                        "the cores, else all cores); with several workers each uses 1")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv=None) -> int:
    """Record one pool's traces."""
    from scenarios.env.live import FullModeConfig

    args = build_parser().parse_args(argv)
    try:
        config = FullModeConfig(pool=args.pool, participants=args.participants, gestures=tuple(args.gestures),
                                takes=args.takes, seed=args.seed, sensing=args.sensing, checkpoint=args.checkpoint,
                                recordings=args.recordings)
        if args.workers < 0 or args.threads < 0:
            raise ValueError(f"--workers and --threads must be >= 0 (0: automatic), got {args.workers}, {args.threads}")
        workers = args.workers or os.cpu_count() or 1
        if workers == 1:
            import torch

            from sg.recognition.train import auto_threads

            torch.set_num_threads(args.threads or auto_threads())
        traces = record_traces(config, workers=workers, progress=not args.no_progress)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    path = traces.save(args.out)
    print(f"wrote {path}: {traces.num_trials} trials, {traces.num_frames} frames, "
          f"{traces.meta['wall_s']} s, model {traces.meta['model_version']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
