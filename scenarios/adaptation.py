"""``python -m scenarios.adaptation``: offline deployment adaptation (P4, paper Table 4) end to end in the world.

1. Deployment: each adapt-pool participant holds ``--deploy-takes`` sessions in front of the
   simulated G1 running the 7-class base model; in a session they perform all 10 gestures back
   to back in a shuffled order (one continuous recording, so uncertain windows can merge across
   gestures as in the paper). The rendered head camera feeds the perception stack and the
   SegmentMiner saves uncertain segments (u > 0.3) with their RGB clips. The robot holds its
   position during deployment sessions, so the whole session stays in view (acting on
   gestures is P5's subject, ``scenarios.greeter``); because it does not react, people keep
   each gesture up a little longer than in the lab (U(0, ``--sustain-s``) s more per gesture).
2. Labelling: the oracle labeler splits each segment at the scripted ground-truth boundaries
   with boundary jitter and 5.6% wrong labels; clips under 3 s are dropped.
3. Verification: the automatic reviewer rejects labels that disagree with the ground truth
   (at ``--reviewer-accuracy``).
4. Adaptation: ``sg.adaptation.adapt`` expands 7 -> 10, fine-tunes on a class-balanced rehearsal memory of
   the original lab windows (``--rehearsal-clips`` per class) plus the verified pseudo-labelled
   windows, and gates the candidate on held-out clips of both: original classes on the lab subjects
   the base model never trained on (its ``val_subjects``), new classes on held-out pseudo-labelled clips.
5. Test: base and fine-tuned model on the held-out 10-class test set, clip by clip, printed in the
   layout of Table 4 beside the paper's numbers: by default five people of the heldout pool who
   never deployed (the paper's "five subjects not used for pseudo-label fine-tuning");
   ``--test-participants 0`` tests on later takes of the deployed people instead.

Everything lands in one run folder ``<out>/adaptation-<UTC time>/``: the deployment trials and
segment store, the ground truth, the pseudo-labelled and test window sets, the adapted
checkpoint (when the gate passed), ``adaptation.json``, ``adaptation.md`` and the figure it embeds,
``per_class_before_after.png`` (per-class test clip accuracy, base and fine-tuned).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from scenarios.report import RunFolder
from scenarios.trial import ProtocolError, check_sensing, make_closed_loop, trial_seed
from sg.adaptation.adapt import AdaptConfig, AdaptationError, adapt, clip_metrics, format_gate, window_probabilities
from sg.adaptation.labeling.base import MIN_CLIP_S, label_store
from sg.adaptation.labeling.oracle import GroundTruth, OracleConfig, OracleLabeler
from sg.adaptation.labeling.review import AutoReviewer
from sg.adaptation.segments.dataset import verified_windows
from sg.adaptation.segments.miner import SegmentMiner
from sg.adaptation.segments.store import SegmentStore, SegmentStoreError
from sg.core.assets import BASE7_CHECKPOINT, DEFAULT_CHECKPOINT
from sg.core.io import atomic_write_bytes
from sg.core.machine import describe_machine
from sg.core.types import ALL_CLASSES, ORIGINAL_CLASSES
from sg.recognition.checkpoint import load_model
from sg.recognition.train import FINAL_NAME, TrainConfigError, select_classes
from sg.recognition.windows import WindowDataset, WindowDatasetError
from sg.runtime.backends import CheckpointMissing, load_recognizer
from sim.motion.participants import POOL_SIZES
from sim.sensors import SENSING_MODES

# Paper Table 4 (real robot, 5 held-out subjects) and §4.3 counts: reference only, never copied into a result.
PAPER_TABLE4 = {
    "accuracy": (64.6, 87.9), "macro_f1": (56.7, 88.5), "original_accuracy": (98.5, 98.5), "new_accuracy": (None, 67.6),
}
PAPER_COUNTS = {"clips_proposed": 271, "clips_kept": 71, "labels_rejected": 4, "pseudo_clips": 67}
PER_CLASS_NAME = "per_class_before_after.png"   # per-class test clip accuracy, base and fine-tuned (scenarios.plots)


@dataclass(frozen=True)
class AdaptationProtocolConfig:
    """Everything that defines one P4 run (the CLI flags, resolved)."""

    base: str
    rehearsal: str
    participants: int = 5
    deploy_takes: int = 6
    test_takes: int = 2
    test_participants: int = 5   # > 0: test on K people of the heldout pool, who never deploy (the paper's 5); 0: later takes
    sensing: str = "rendered"
    seed: int = 0
    workers: int = 1
    wrong_label_rate: float = 0.056
    jitter_s: float = 0.3
    reviewer_accuracy: float = 1.0
    min_clip_s: float = MIN_CLIP_S
    context_s: float = 3.0    # video (and skeleton) kept before and after each uncertain span: a gesture lasts 2-4 s
    # Uncertain windows this close merge into one segment. None: ``context_s``, so two uncertain
    # moments whose saved clips would overlap are one segment and no moment is stored or labelled twice.
    merge_gap_s: float | None = None
    sustain_s: float = 1.5    # each deployment gesture is kept up U(0, sustain_s) s longer than a lab take
    rehearsal_clips: int | None = 30  # rehearsal memory, clips per original class (None: all of --rehearsal)
    epochs: int = 50
    lr: float = 0.005
    freeze_epochs: int = 5
    batch_size: int = 64
    out: str = "runs"
    install: str | None = None

    def __post_init__(self):
        for name in ("participants", "deploy_takes", "test_takes", "workers", "epochs", "batch_size"):
            if getattr(self, name) < 1:
                raise ProtocolError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        check_sensing(self.sensing)
        if self.merge_gap_s is None:
            object.__setattr__(self, "merge_gap_s", self.context_s)
        if self.sustain_s < 0 or (self.rehearsal_clips is not None and self.rehearsal_clips < 1):
            raise ProtocolError(f"--sustain-s must be >= 0 and --rehearsal-clips >= 1, got {self.sustain_s}, "
                                f"{self.rehearsal_clips}")
        if not 0 <= self.test_participants <= POOL_SIZES["heldout"]:
            raise ProtocolError(f"--test-participants must be in [0, {POOL_SIZES['heldout']}] (the heldout pool), "
                                f"got {self.test_participants}")
        if not Path(self.rehearsal).is_file():
            raise ProtocolError(f"--rehearsal {self.rehearsal}: file not found (build the lab pool's windows with "
                                "python -m sim.dataset --pool lab --out data/lab.npz)")


Interval = tuple[float, float, str]


def take_intervals(rec, gesture: str, offset: float = 0.0) -> list[Interval]:
    """Ground truth of one generated take: idle lead-in, the gesture (onset to end of retraction), idle tail."""
    seg = rec.meta.get("segments", {})
    duration = float(rec.duration)
    if gesture != "idle" and "onset" in seg and "retraction" in seg:
        a, b = float(seg["onset"][0]), min(float(seg["retraction"][1]), duration)
    else:
        a, b = 0.0, duration
    out = [(a, b, gesture)]
    if a > 0:
        out.insert(0, (0.0, a, "idle"))
    if duration > b:
        out.append((b, duration, "idle"))
    return [(x + offset, y + offset, lab) for x, y, lab in out]


def merge_intervals(intervals: Sequence[Interval]) -> list[Interval]:
    """Join touching intervals of the same label (an idle tail and the next idle lead-in are one action)."""
    out: list[Interval] = []
    for a, b, lab in sorted(intervals):
        if out and out[-1][2] == lab and a <= out[-1][1] + 1e-6:
            out[-1] = (out[-1][0], max(b, out[-1][1]), lab)
        else:
            out.append((a, b, lab))
    return out


def session_recording(participant, gestures: Sequence[str], take: int, crossfade_s: float = 0.3,
                      sustain_s: Sequence[float] | None = None):
    """(recording, ground truth): one take of each gesture back to back, as one continuous performance.

    Each take starts where the previous one ended: the difference between the last pose of one
    take and the first pose of the next decays linearly over ``crossfade_s``. ``sustain_s[i]``
    keeps gesture i going that much longer than its lab take (``perform``'s sustain).
    """
    from sim.motion.gestures import perform
    from sim.motion.recording import UNLABELED, Recording, validate_recording

    sustain = [float(x) for x in sustain_s] if sustain_s else [0.0] * len(gestures)
    if len(sustain) != len(gestures):
        raise ProtocolError(f"session_recording: {len(sustain)} sustain values for {len(gestures)} gestures")
    takes = [perform(participant, g, take, sustain_s=x) for g, x in zip(gestures, sustain)]
    fps = float(takes[0].fps)
    n_fade = max(1, int(round(crossfade_s * fps)))
    joints, phases, truth = [], [], []
    offset = 0.0
    for g, rec in zip(gestures, takes):
        j = np.array(rec.joints, np.float32)
        if joints:
            gap = joints[-1][-1] - j[0]
            ramp = np.clip(1.0 - np.arange(len(j)) / n_fade, 0.0, 1.0)[:, None, None]
            j = j + ramp * gap
        joints.append(j)
        phases.append(np.asarray(rec.phases, np.float32).reshape(-1, 2) + offset)
        truth.extend(take_intervals(rec, g, offset))
        offset += len(j) / fps
    meta = dict(takes[0].meta)
    meta.update(session={"gestures": list(gestures), "take": int(take)}, take=int(take), gesture=UNLABELED)
    rec = Recording(joints=np.concatenate(joints).astype(np.float32), fps=fps, label=UNLABELED, participant=takes[0].participant,
                    phases=np.concatenate(phases), meta=meta)
    validate_recording(rec, source=f"session {participant.participant_id} take {take}")
    return rec, merge_intervals(truth)


@dataclass(frozen=True)
class Session:
    """One deployment session: who, which take of every gesture, in which order, where."""

    session_id: str
    participant: int      # index in the adapt pool
    take: int
    gestures: tuple[str, ...]
    seed: int
    distance_m: float
    sustain_s: tuple[float, ...] = ()   # per gesture: how much longer than the lab take it is kept up


def plan_sessions(config: "AdaptationProtocolConfig") -> list[Session]:
    """participants x deploy takes sessions; gesture order, distance and sustains drawn from each session's seed."""
    out = []
    for p in range(config.participants):
        for take in range(config.deploy_takes):
            i = len(out)
            seed = trial_seed(config.seed, i)
            rng = np.random.default_rng(seed)
            order = tuple(ALL_CLASSES[k] for k in rng.permutation(len(ALL_CLASSES)))
            distance = float(rng.uniform(2.0, 2.5))
            sustain = tuple(round(float(x), 3) for x in rng.uniform(0.0, config.sustain_s, len(order)))
            out.append(Session(f"session-{i:03d}", p, take, order, seed, distance, sustain))
    return out


_WORKER: dict = {}


def _init_session_worker(base: str, sensing: str, store_dir: str, context_s: float, merge_gap_s: float,
                         threads: int) -> None:
    import torch

    torch.set_num_threads(threads)
    recognizer = load_recognizer(base)
    _WORKER.update(loop=make_closed_loop(recognizer, sensing=sensing), store=SegmentStore(store_dir),
                   version=str(recognizer.version), context_s=context_s, merge_gap_s=merge_gap_s)


class HoldPosition:
    """The deployment sessions' policy: the robot never acts, so the whole session stays in view."""

    def decide(self, obs, now: float) -> None:
        """Never a command."""
        return None

    def reset(self) -> None:
        """Nothing to forget."""


def _run_session(session: Session) -> dict:
    """Replay one session through the robot's loop: camera -> perception -> miner (the robot holds position)."""
    from sg.runtime.loop import GreeterLoop
    from sim.motion.participants import make_pool
    from sim.world import PersonSpec

    closed, store = _WORKER["loop"], _WORKER["store"]
    person = make_pool("adapt")[session.participant]
    rec, _ = session_recording(person, session.gestures, session.take, sustain_s=session.sustain_s)
    t0 = time.perf_counter()
    world = closed.world
    world.reset([PersonSpec(recording=rec, distance=session.distance_m, bearing=0.0, facing=0.0)], seed=session.seed)
    miner = SegmentMiner(store, pre_roll_s=_WORKER["context_s"], post_roll_s=_WORKER["context_s"],
                         merge_gap_s=_WORKER["merge_gap_s"], model_version=_WORKER["version"],
                         session=session.session_id)
    loop = GreeterLoop(closed.loop.camera, closed.stack, HoldPosition(), closed.loop.robot, miner=miner,
                       clock=lambda: float(world.t))
    loop.reset(float(world.t))
    frames = int(round(rec.duration * float(world.config.fps)))
    for _ in range(frames):
        loop.step()
        world.step()
    miner.close()
    st = miner.stats
    return {"session": session.session_id, "participant": person.participant_id, "take": session.take,
            "gestures": list(session.gestures), "duration_s": round(float(rec.duration), 2), "frames": frames,
            "windows": st.windows_seen, "windows_mined": st.windows_mined, "segments": st.segments_written,
            "write_failures": st.write_failures, "wall_s": round(time.perf_counter() - t0, 1)}


def run_sessions(config: "AdaptationProtocolConfig", sessions: Sequence[Session], store_dir: Path,
                 progress: bool = True) -> list[dict]:
    """All deployment sessions, in ``config.workers`` processes; results in session order."""
    from tqdm import tqdm

    bar = tqdm(total=len(sessions), desc="deployment sessions", unit="session", disable=not progress)
    rows = []
    if config.workers == 1:
        _init_session_worker(config.base, config.sensing, str(store_dir), config.context_s, config.merge_gap_s,
                             max(1, os.cpu_count() or 1))
        try:
            for s in sessions:
                rows.append(_run_session(s))
                bar.update(1)
        finally:
            _WORKER["loop"].close()
            _WORKER["store"].close()
            _WORKER.clear()
    else:
        with ProcessPoolExecutor(config.workers, mp_context=get_context("spawn"), initializer=_init_session_worker,
                                 initargs=(config.base, config.sensing, str(store_dir), config.context_s,
                                           config.merge_gap_s, 1)) as ex:
            for row in ex.map(_run_session, sessions):
                rows.append(row)
                bar.update(1)
    bar.close()
    return rows


def ground_truth_of(config: "AdaptationProtocolConfig", sessions: Sequence[Session]) -> GroundTruth:
    """The scripted timelines of the sessions, keyed by session id (the miner's session)."""
    from sim.motion.participants import make_pool

    pool = make_pool("adapt")
    return GroundTruth({s.session_id: session_recording(pool[s.participant], s.gestures, s.take,
                                                        sustain_s=s.sustain_s)[1] for s in sessions})


def build_test_set(config: AdaptationProtocolConfig, progress: bool = True) -> WindowDataset:
    """Held-out 10-class windows: people of the heldout pool who never deployed, or later takes of the deployed."""
    from sim.dataset import IDLE_CLIP_SUFFIX, DatasetConfig, build, make_tasks

    if config.test_participants:
        pool = "heldout"
        tasks = make_tasks(pool, ALL_CLASSES, config.test_takes, config.seed + 1, config.test_participants)
        role = f"{config.test_participants} people of the heldout pool, who never deployed"
    else:
        pool = "adapt"
        tasks = make_tasks(pool, ALL_CLASSES, config.deploy_takes + config.test_takes, config.seed + 1,
                           config.participants)
        tasks = [t for t in tasks if t.take >= config.deploy_takes]
        role = f"takes {config.deploy_takes}.. of the deployed participants"
    data = build(tasks, ALL_CLASSES, DatasetConfig(sensing=config.sensing), workers=config.workers, progress=progress,
                 meta={"pool": pool, "role": "P4 held-out test: " + role})
    # A test clip is one gesture performance: the idle lead-in and tail of a gesture take are not part of it.
    return data.subset(np.array([not str(c).endswith(IDLE_CLIP_SUFFIX) for c in data.clip]))


def pseudo_clip_counts(pseudo: WindowDataset) -> dict[str, int]:
    """Verified pseudo-labelled clips per class."""
    return {c: len(set(pseudo.clip[pseudo.label == k].tolist())) for k, c in enumerate(pseudo.classes)
            if np.any(pseudo.label == k)}


def _pct(x) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{100 * x:.1f}"


def format_table4(results: dict) -> str:
    """The paper's Table 4 layout, ours beside the paper's, plus the mining and labelling counts."""
    rows = [("Overall 10-class clip accuracy", "accuracy"), ("Clip macro F1", "macro_f1"),
            ("Original 7-class clip accuracy", "original_accuracy"), ("New 3-class clip accuracy", "new_accuracy")]
    base, tuned = results["test"]["base"], results["test"].get("fine_tuned")
    lines = ["| Metric | Base | Fine-tuned | Δ | paper: Base | Fine-tuned | Δ |", "|---|---|---|---|---|---|---|"]
    for name, key in rows:
        b = None if key == "new_accuracy" else base[key]  # the base model cannot predict new classes
        f = tuned[key] if tuned else None
        d = (f - b) if (b is not None and f is not None and math.isfinite(b) and math.isfinite(f)) else None
        pb, pf = PAPER_TABLE4[key]
        pd = f"{pf - pb:+.1f}" if pb is not None else "-"
        lines.append(f"| {name} | {_pct(b)} | {_pct(f)} | {'-' if d is None else f'{100 * d:+.1f}'} | "
                     f"{'-' if pb is None else pb} | {pf} | {pd} |")
    c = results["counts"]
    lines += [
        "",
        f"test set: {base['clips']} clips ({results.get('test_role', 'held out')}), clip = majority vote of its windows",
        f"mining: {c['sessions']} deployment sessions ({c['session_seconds']:g} s) -> {c['segments']} uncertain "
        "segments (u > 0.3)",
        f"labelling: {c['clips_proposed']} single-action clips proposed, {c['clips_kept']} kept after the "
        f"{results['config']['min_clip_s']:g} s rule (paper: {PAPER_COUNTS['clips_proposed']} -> {PAPER_COUNTS['clips_kept']})",
        f"verification: {c['labels_rejected']} labels rejected, {c['pseudo_clips']} clips used "
        f"({c['pseudo_windows']} windows) (paper: {PAPER_COUNTS['labels_rejected']} rejected, {PAPER_COUNTS['pseudo_clips']} used)",
        *([f"verified clips per class: {', '.join(f'{k} {n}' for k, n in c['pseudo_clips_per_class'].items())}"]
          if c.get("pseudo_clips_per_class") else []),
        *(["fine-tuned column: the candidate the gate REFUSED (tested for the record; not written, not installed)"]
          if tuned and not results["test"].get("fine_tuned_installable", True) else []),
        "gate: " + ("passed" if results["gate"]["passed"] else
                    ("not run: " if results["gate"].get("ran") is False else "REFUSED: ") + "; ".join(results["gate"]["reasons"])),
    ]
    return "\n".join(lines)


def _epoch_seconds(work_dir: Path) -> float:
    """Seconds of every fine-tuning epoch recorded in sg.recognition.train's history (0 when there is none)."""
    try:
        return float(sum(h.get("seconds", 0.0) for h in json.loads((work_dir / "history.json").read_text())))
    except (OSError, json.JSONDecodeError, TypeError, AttributeError):
        return 0.0


# Settings that may differ between a run and its resumption (where results go, how many processes).
_RESUMABLE = ("out", "install", "workers")
# Fine-tuning settings may change too: the mined, labelled deployment is reused and the fine-tune starts over.
_REFINE = ("rehearsal_clips", "epochs", "lr", "freeze_epochs", "batch_size")


def resume_folder(config: AdaptationProtocolConfig, folder: str | os.PathLike) -> Path:
    """An interrupted or finished run's folder, checked against this config.

    Deployment and labelling settings must match (``_RESUMABLE`` may differ). When a fine-tuning
    setting (``_REFINE``) differs, the earlier fine-tune and its report are set aside, never
    deleted, and config.json records the new settings.
    """
    folder = Path(folder)
    try:
        saved = json.loads((folder / "config.json").read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ProtocolError(f"--resume {folder}: no readable config.json ({e})") from None
    ours = json.loads(json.dumps(asdict(config)))
    differ = [k for k in ours if k not in _RESUMABLE + _REFINE and saved.get(k) != ours[k]]
    if differ:
        raise ProtocolError(f"--resume {folder}: config.json differs in field(s) " + ", ".join(
            f"{k} ({saved.get(k)!r} there, {ours[k]!r} now)" for k in differ))
    if any(saved.get(k) != ours[k] for k in _REFINE):
        stamp = time.strftime("%Y%m%d-%H%M%S")
        for name in ("adapted.work", "adapted.safetensors", "adaptation.json", "adaptation.md"):
            if (folder / name).exists():
                (folder / name).rename(folder / f"{name}.before-{stamp}")
        earlier = saved.pop("earlier_fine_tunes", []) + [{k: saved.get(k) for k in _REFINE} | {"set_aside": stamp}]
        atomic_write_bytes(folder / "config.json", json.dumps({**saved, **{k: ours[k] for k in _REFINE},
                                                               "earlier_fine_tunes": earlier}, indent=1).encode())
    return folder


def run(config: AdaptationProtocolConfig, progress: bool = True, resume: str | os.PathLike | None = None) -> tuple[Path, dict]:
    """The whole protocol; returns (run folder, results).

    ``resume``: an earlier run's folder. Finished deployment sessions, labels, review decisions,
    the test set and the fine-tune's last epoch are kept, and the rest is done; with other
    fine-tuning settings the kept deployment is fine-tuned again (see :func:`resume_folder`).
    """
    t_start = time.perf_counter()
    load_recognizer(config.base)  # fail fast on a bad checkpoint or rehearsal file, before any session runs
    base_model, base_meta = load_model(config.base)
    base_classes = tuple(base_meta["classes"])
    try:  # rehearsal is the original human-labelled data: the base model's classes only (a 10-class lab file is fine)
        rehearsal = select_classes(WindowDataset.load(config.rehearsal), base_classes)
    except (WindowDatasetError, TrainConfigError) as e:
        raise ProtocolError(f"--rehearsal {config.rehearsal}: {e}") from None
    if resume is None:
        folder = RunFolder(config.out, "adaptation").path
        atomic_write_bytes(folder / "config.json", json.dumps({**asdict(config), "machine": describe_machine(),
                                                               "command": " ".join(sys.argv)}, indent=1).encode())
    else:
        folder = resume_folder(config, resume)
    sessions = plan_sessions(config)
    if (folder / "sessions.json").is_file():  # written only after every session finished
        rows = json.loads((folder / "sessions.json").read_text())
    else:
        if (folder / "segments").exists():  # an interrupted deployment: set aside, never deleted
            (folder / "segments").rename(folder / f"segments.interrupted-{time.strftime('%Y%m%d-%H%M%S')}")
        rows = run_sessions(config, sessions, folder / "segments", progress=progress)
        atomic_write_bytes(folder / "sessions.json", json.dumps(rows, indent=1).encode())
    t_deploy = time.perf_counter() - t_start

    gt = ground_truth_of(config, sessions)
    gt.save(folder / "ground_truth.json")
    store = SegmentStore(folder / "segments")
    n_segments = len(store.records())
    labeler = OracleLabeler(gt, OracleConfig(wrong_label_rate=config.wrong_label_rate,
                                             boundary_jitter_s=config.jitter_s, seed=config.seed))
    # Both passes only touch what is not yet labelled / decided, so a resumed run adds nothing twice;
    # the counts come from the store.
    label_store(store, labeler, min_clip_s=config.min_clip_s, progress=progress)
    AutoReviewer(store, gt, accuracy=config.reviewer_accuracy, seed=config.seed).review()
    labels = store.labels()
    pseudo, export = verified_windows(store, ALL_CLASSES, min_clip_s=config.min_clip_s)
    pseudo.save(folder / "pseudo.npz")
    store.close()

    if (folder / "test.npz").is_file():
        test = WindowDataset.load(folder / "test.npz")
    else:
        test = build_test_set(config, progress=progress)
        test.save(folder / "test.npz")
    test_role = test.meta["role"].split(": ", 1)[-1]
    adapt_cfg = AdaptConfig(lr=config.lr, epochs=config.epochs, freeze_backbone_epochs=config.freeze_epochs,
                            batch_size=config.batch_size, seed=42 + config.seed,
                            rehearsal_clips_per_class=config.rehearsal_clips,
                            # The deployment workers have exited; the load average still counts them for a minute.
                            threads=os.cpu_count() or 1)
    command = "python -m scenarios.adaptation " + " ".join(sys.argv[1:])
    t0 = time.perf_counter()
    try:
        result = adapt(config.base, rehearsal, pseudo, folder / "adapted.safetensors", config=adapt_cfg,
                       command=command, progress=progress)
        gate_info, gate_table, checkpoint = result.gate.to_dict(), format_gate(result.gate), result.checkpoint
        gate_info["validation"] = result.validation_rule
        gate_table += f"\n\nValidation clips: {result.validation_rule}."
    except AdaptationError as e:  # e.g. no verified clip of a new class: nothing to fine-tune on
        gate_info, gate_table, checkpoint = {"passed": False, "ran": False, "reasons": [str(e)]}, f"not run: {e}", None
    t_adapt = time.perf_counter() - t0

    test_res = {"base": asdict(clip_metrics(window_probabilities(base_model, base_classes, test, ALL_CLASSES), test,
                                            ORIGINAL_CLASSES))}
    # A refused candidate is tested too (and said to be refused): what the gate kept from deployment is worth seeing.
    refused = folder / "adapted.work" / FINAL_NAME
    tested = checkpoint if checkpoint is not None else (refused if gate_info.get("ran", True) and refused.is_file() else None)
    test_res["fine_tuned"] = None
    if tested is not None:
        tuned, tuned_meta = load_model(tested)
        test_res["fine_tuned"] = asdict(clip_metrics(window_probabilities(tuned, tuple(tuned_meta["classes"]), test,
                                                                          ALL_CLASSES), test, ORIGINAL_CLASSES))
    test_res["fine_tuned_installable"] = checkpoint is not None
    results = {
        "config": asdict(config),
        "machine": describe_machine(),
        "counts": {"sessions": len(rows), "session_seconds": round(sum(r["duration_s"] for r in rows), 1),
                   "segments": n_segments, "clips_proposed": len(labels), "clips_kept": sum(r.kept for r in labels),
                   "labels_rejected": sum(r.decision == "reject" for r in labels),
                   "labels_accepted": sum(r.decision in ("accept", "relabel") for r in labels),
                   "pseudo_clips": export.clips_used, "pseudo_windows": export.windows,
                   "pseudo_clips_per_class": pseudo_clip_counts(pseudo), "rehearsal_windows": len(rehearsal),
                   "test_windows": len(test)},
        "gate": gate_info,
        "gate_table": gate_table,
        "test": test_res,
        "test_role": test_role,
        "checkpoint": str(checkpoint) if checkpoint else None,
        # This invocation's wall time; a resumed run also reports every fine-tuning epoch's seconds so far.
        "wall_time_s": {"deployment": round(t_deploy, 1), "adaptation": round(t_adapt, 1),
                        "total": round(time.perf_counter() - t_start, 1),
                        "fine_tune_epochs": round(_epoch_seconds(folder / "adapted.work"), 1)},
        "resumed": resume is not None,
        "command": command,
    }
    if checkpoint is not None and config.install:
        dest = Path(config.install)
        dest.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(dest, Path(checkpoint).read_bytes())
        results["installed"] = str(dest)
    atomic_write_bytes(folder / "adaptation.json", json.dumps(results, indent=1).encode())
    from scenarios.plots import per_class_before_after

    tuned_per_class = test_res["fine_tuned"]["per_class"] if test_res["fine_tuned"] else None
    per_class_before_after(folder / PER_CLASS_NAME,
                           [c for c in ALL_CLASSES if c in test_res["base"]["per_class"] or c in (tuned_per_class or {})],
                           test_res["base"]["per_class"], tuned_per_class,
                           new=[c for c in ALL_CLASSES if c not in ORIGINAL_CLASSES],
                           labels=("base", "fine-tuned" + ("" if checkpoint is not None else " (refused by the gate)")),
                           title=f"held-out test clips ({test_res['base']['clips']}), clip = majority vote of its windows")
    md = (f"# Offline deployment adaptation (P4, paper Table 4)\n\n{format_table4(results)}\n\n"
          f"![Per-class clip accuracy on the test set, base and fine-tuned]({PER_CLASS_NAME})\n\n"
          f"## Gate (validation clips held out of the training sets)\n\n{results['gate_table']}\n\n"
          f"Wall time: {results['wall_time_s']} s on {results['machine']}.\n\nCommand: `{command}`\n")
    atomic_write_bytes(folder / "adaptation.md", md.encode())
    return folder, results


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Every option's default in its help; the description keeps its own line breaks."""


def build_parser() -> argparse.ArgumentParser:
    """The CLI of the adaptation protocol."""
    p = argparse.ArgumentParser(prog="python -m scenarios.adaptation", formatter_class=_HelpFormatter,
                                description=__doc__ + "\nThe protocol and its metrics: docs/protocols.md, P4.\n")
    p.add_argument("--base", default=BASE7_CHECKPOINT,
                   help="the deployed 7-class checkpoint (python -m sg.recognition.train on the lab pool's 7 classes)")
    p.add_argument("--rehearsal", default="data/lab.npz",
                   help="original human-labelled windows (python -m sim.dataset --pool lab --out data/lab.npz); only "
                        "the base model's classes are used")
    p.add_argument("--rehearsal-clips", type=int, default=30,
                   help="rehearsal memory: clips per original class drawn from --rehearsal (0: all of them)")
    p.add_argument("--participants", type=int, default=5, help="adapt-pool participants (the pool has 5)")
    p.add_argument("--deploy-takes", type=int, default=6, help="deployment sessions per participant (each: all 10 gestures)")
    p.add_argument("--sustain-s", type=float, default=1.5,
                   help="deployment gestures are kept up U(0, this) s longer than lab takes: the robot does not react")
    p.add_argument("--test-takes", type=int, default=2, help="held-out test takes per participant and gesture")
    p.add_argument("--test-participants", type=int, default=AdaptationProtocolConfig.test_participants,
                   help="K > 0: test on K people of the heldout pool, who never deploy (the paper: five subjects not used "
                        "for pseudo-label fine-tuning; docs/protocols.md, P4); 0: test on later takes of the deployed "
                        "participants")
    p.add_argument("--sensing", choices=SENSING_MODES, default="rendered",
                   help="keypoints from the rendered head camera, or exact projected keypoints")
    p.add_argument("--seed", type=int, default=0, help="seed of placements, noise, labelling errors and review")
    p.add_argument("--workers", type=int, default=0,
                   help="worker processes for the deployment trials and the test set (0: one per CPU core); results "
                        "do not depend on it")
    p.add_argument("--wrong-label-rate", type=float, default=0.056, help="oracle labeler: wrong labels (paper: 5.6%%)")
    p.add_argument("--jitter", type=float, default=0.3, help="oracle labeler: std of clip-boundary jitter, seconds")
    p.add_argument("--reviewer-accuracy", type=float, default=1.0,
                   help="automatic reviewer: probability of judging a label correctly")
    p.add_argument("--min-clip-s", type=float, default=MIN_CLIP_S, help="drop pseudo-label clips shorter than this (paper: 3 s)")
    p.add_argument("--context-s", type=float, default=3.0,
                   help="seconds of video and skeleton the miner keeps before and after each uncertain span (its pre/post "
                        "roll): uncertain spans are often one 0.5 s window, and the labeller must see the whole 2-4 s "
                        "gesture around it")
    p.add_argument("--merge-gap-s", type=float, default=None,
                   help="miner: also merge uncertain windows of a track this many seconds apart (unset: --context-s, "
                        "so no moment is saved in two clips; 0 = only overlapping windows merge)")
    p.add_argument("--epochs", type=int, default=50, help="fine-tuning epochs (paper: 50)")
    p.add_argument("--lr", type=float, default=0.005, help="fine-tuning learning rate (paper: 0.005)")
    p.add_argument("--freeze-epochs", type=int, default=5, help="epochs with the backbone frozen (paper: 5)")
    p.add_argument("--batch-size", type=int, default=64, help="fine-tuning minibatch (paper: 64)")
    p.add_argument("--out", default="runs", help="root of run folders (writes <out>/adaptation-<UTC time>/)")
    p.add_argument("--install", default=None, metavar="PATH",
                   help=f"copy the adapted checkpoint here when the gate passes (e.g. {DEFAULT_CHECKPOINT}, "
                        "the greeter's default); its metadata records the commands that produced it; unset: "
                        "nothing is installed")
    p.add_argument("--resume", default=None, metavar="RUN_FOLDER",
                   help="continue an interrupted run in its folder (same flags): finished sessions, labels, decisions, "
                        "the test set and the fine-tune's last epoch are kept; with other fine-tuning flags "
                        "(--rehearsal-clips, --epochs, --lr, --freeze-epochs, --batch-size) the finished deployment is "
                        "fine-tuned again and the earlier fine-tune is set aside; unset: a new run")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point."""
    args = build_parser().parse_args(argv)
    try:
        if args.workers < 0:
            raise ProtocolError(f"--workers must be >= 0 (0: one per CPU core), got {args.workers}")
        config = AdaptationProtocolConfig(
            base=args.base, rehearsal=args.rehearsal, participants=args.participants, deploy_takes=args.deploy_takes,
            test_takes=args.test_takes, test_participants=args.test_participants, sensing=args.sensing, seed=args.seed,
            workers=args.workers or os.cpu_count() or 1,
            wrong_label_rate=args.wrong_label_rate, jitter_s=args.jitter, reviewer_accuracy=args.reviewer_accuracy,
            min_clip_s=args.min_clip_s, context_s=args.context_s, merge_gap_s=args.merge_gap_s, sustain_s=args.sustain_s,
            rehearsal_clips=args.rehearsal_clips or None, epochs=args.epochs, lr=args.lr,
            freeze_epochs=args.freeze_epochs, batch_size=args.batch_size, out=args.out, install=args.install)
        folder, results = run(config, progress=not args.no_progress, resume=args.resume)
    except (ProtocolError, CheckpointMissing, AdaptationError, SegmentStoreError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_table4(results))
    print(f"\nwall time {results['wall_time_s']['total']} s; run folder: {folder}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
