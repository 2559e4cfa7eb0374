"""``python -m scenarios.greeter``: the paper's live closed-loop protocol (P5, Table 5) in MuJoCo.

Each participant of the live pool (never seen by training) performs each gesture ``--trials``
times in front of the simulated G1; the head camera is rendered and fed to the same perception
stack and conservative controller as on the robot. The run folder holds the resolved config,
one CSV row per trial, a summary JSON and a Markdown report with the paper's numbers beside ours.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Collection, Sequence


from scenarios.metrics import TrialRecord, score_trial
from scenarios.report import RunFolder, fidelity_line, format_table5
from scenarios.scenario_file import Scenario, explicit_options, load_scenario, shipped_scenarios
from scenarios.trial import (ClosedLoop, ProtocolError, TrialConfig, TrialSpec, check_sensing, gesture_onset, lead_in,
                             make_closed_loop, stroke_span, trial_seed, with_conditions)
from sg.core.assets import DEFAULT_CHECKPOINT
from sg.core.cli import NameList, make_parser
from sg.core.io import atomic_write_text
from sg.core.machine import describe_machine
from sg.core.types import ALL_CLASSES
from sg.runtime.backends import CheckpointMissing, load_recognizer
from sim.scene import AVATAR_KINDS
from sim.sensors import NOISE_MODELS, SENSING_MODES
from sim.world import WorldConfig



@dataclass(frozen=True)
class GreeterConfig:
    """Everything that defines a greeter protocol run (the CLI flags, resolved)."""

    participants: int = 5
    trials: int = 3                       # per gesture per participant
    gestures: tuple[str, ...] = ALL_CLASSES
    seed: int = 0
    workers: int = 1
    sensing: str = "rendered"
    checkpoint: str = DEFAULT_CHECKPOINT
    backend: str = "torch"                # recognizer inference: torch (as the paper), onnx, auto
    policy: str | None = None             # ConservativeParams JSON
    recordings: str | None = None         # folder of sg-recording/1 files instead of the live pool
    pool: str = "live"
    rerun: str | None = None
    video: bool = False
    out: str = "runs"
    mine: bool = False
    trial: TrialConfig = field(default_factory=TrialConfig)
    world: WorldConfig = field(default_factory=WorldConfig)          # its sensing follows ``sensing``
    faults: dict = field(default_factory=dict)   # fault name -> parameters (scenarios.faults.plan), every trial
    scenario: str | None = None                  # the scenario file the conditions came from; None: the paper's

    def __post_init__(self):
        if self.participants < 1:
            raise ProtocolError(f"--participants must be >= 1, got {self.participants}")
        if self.trials < 1:
            raise ProtocolError(f"--trials must be >= 1, got {self.trials}")
        if self.workers < 1:
            raise ProtocolError(f"--workers must be >= 1, got {self.workers}")
        if self.backend not in ("torch", "onnx", "auto"):
            raise ProtocolError(f"--backend must be torch, onnx or auto, got {self.backend!r}")
        check_sensing(self.sensing)
        unknown = [g for g in self.gestures if g not in ALL_CLASSES]
        if unknown or not self.gestures:
            raise ProtocolError(f"--gestures: unknown {unknown or 'empty list'}; known: {', '.join(ALL_CLASSES)}")
        if self.world.sensing != self.sensing:
            object.__setattr__(self, "world", replace(self.world, sensing=self.sensing))


def live_pool_specs(config: GreeterConfig) -> list[TrialSpec]:
    """Participants x gestures x takes of the generated pool, in that order, each with its drawn idle lead-in."""
    from sim.motion.gestures import perform
    from sim.motion.participants import make_pool

    people = make_pool(config.pool, config.participants)
    if len(people) < config.participants:
        raise ProtocolError(f"--participants {config.participants}: the {config.pool} pool has only {len(people)}")
    specs = []
    for person in people:
        for gesture in config.gestures:
            for take in range(config.trials):
                i = len(specs)
                seed = trial_seed(config.seed, i)
                recording = perform(person, gesture, take, lead_in_s=lead_in(seed, config.trial), jitter_lead_in=False)
                specs.append(TrialSpec(index=i, participant=person.participant_id, gesture=gesture, take=take,
                                       recording=recording, seed=seed))
    return specs


def recording_specs(config: GreeterConfig) -> list[TrialSpec]:
    """One trial per sg-recording/1 file under ``config.recordings``, subfolders included (label = gesture), by path."""
    from sim.motion.recording import load_recording

    folder = Path(config.recordings)
    if not folder.is_dir():
        raise ProtocolError(f"--recordings {folder}: not a folder")
    files = sorted(folder.rglob("*.npz"))   # sim.motion build writes one subfolder per participant
    if not files:
        raise ProtocolError(f"--recordings {folder}: no .npz recordings in it")
    specs: list[TrialSpec] = []
    takes: dict[tuple[str, str], int] = {}
    for path in files:
        rec = load_recording(path)
        if rec.label not in ALL_CLASSES:
            raise ProtocolError(f"recording {path}: field 'label' is {rec.label!r}; the protocol needs one of "
                                f"{', '.join(ALL_CLASSES)}")
        if rec.label not in config.gestures:
            continue
        take = takes.get((rec.participant, rec.label), 0)
        takes[(rec.participant, rec.label)] = take + 1
        i = len(specs)
        specs.append(TrialSpec(index=i, participant=rec.participant, gesture=rec.label, take=take,
                               recording=rec, seed=trial_seed(config.seed, i)))
    if not specs:
        raise ProtocolError(f"--recordings {folder}: no recording of the selected gestures {list(config.gestures)}")
    return specs


def build_specs(config: GreeterConfig) -> list[TrialSpec]:
    """The protocol's trials, under the run's conditions (placement, walk-in, bystanders, faults)."""
    from sim.motion.participants import make_pool

    specs = recording_specs(config) if config.recordings else live_pool_specs(config)
    # Bystanders and a crossing person are the pool's other people.
    people = make_pool(config.pool) if config.trial.bystanders or "crossing_person" in config.faults else ()
    return [with_conditions(spec, config.trial, config.faults, people) for spec in specs]


def apply_scenario(config: GreeterConfig, scenario: Scenario, explicit: Collection[str] = frozenset()) -> GreeterConfig:
    """``config`` under the scenario's conditions, with its [protocol] values for every flag not in ``explicit``."""
    protocol = {key: value for key, value in scenario.protocol.items() if key not in explicit}
    return replace(config, **protocol, trial=scenario.trial, world=scenario.world, faults=scenario.faults,
                   scenario=scenario.source)


def load_policy_params(path: str | None):
    """ConservativeParams from a JSON file, or the paper's defaults."""
    from sg.control.conservative import ConservativeParams

    if path is None:
        return ConservativeParams()
    if not Path(path).is_file():
        raise ProtocolError(f"--policy-params {path}: file not found")
    return ConservativeParams.load(path)


def miner_factory(run_dir: Path, model_version: str):
    """(per-trial SegmentMiner factory, store closer) writing into ``<run>/segments`` (contract E)."""
    try:
        from sg.adaptation.segments.miner import SegmentMiner
        from sg.adaptation.segments.store import SegmentStore
    except ImportError as e:
        raise ProtocolError(f"--mine needs sg.adaptation.segments (SegmentMiner, SegmentStore), which is not available: {e}") from e
    store = SegmentStore(run_dir / "segments")
    # One miner per trial, named after it, so segment ids do not depend on which worker ran it.
    factory = lambda spec: SegmentMiner(store, model_version=model_version, session=f"trial-{spec.index:04d}")
    return factory, store.close


# --- one process's closed loop ------------------------------------------------------------

_LOOP: ClosedLoop | None = None
_CONFIG: GreeterConfig | None = None
_RUN_DIR: Path | None = None


def _open_loop(config: GreeterConfig, run_dir: Path) -> ClosedLoop:
    recognizer = load_recognizer(config.checkpoint, config.backend)
    factory, on_close = miner_factory(run_dir, str(recognizer.version)) if config.mine else (None, None)
    return make_closed_loop(recognizer, sensing=config.sensing, policy_params=load_policy_params(config.policy),
                            world_seed=config.seed, miner_factory=factory, on_close=on_close,
                            world_config=config.world, faults=bool(config.faults))


def _init_worker(config: GreeterConfig, run_dir: Path, threads: int) -> None:
    global _LOOP, _CONFIG, _RUN_DIR
    import torch

    torch.set_num_threads(threads)
    _CONFIG, _RUN_DIR = config, run_dir
    _LOOP = _open_loop(config, run_dir)


def _observers(config: GreeterConfig, run_dir: Path, spec: TrialSpec, loop: ClosedLoop) -> list:
    observers = []
    if config.rerun:
        from scenarios.visualize import trial_logger

        observers.append(trial_logger(config.rerun, run_dir, spec.index, loop.recognizer.classes))
    if config.video:
        from scenarios.visualize import VideoTrialWriter

        observers.append(VideoTrialWriter(run_dir / "video" / f"trial-{spec.index:04d}.mp4"))
    return observers


def failed_trial(spec: TrialSpec, error: str, sensing: str) -> TrialRecord:
    """The record of a trial that raised: a failure with its error, nothing observed."""
    return score_trial(trial=spec.index, participant=spec.participant, gesture=spec.gesture, take=spec.take,
                       distance_m=float("nan") if spec.distance_m is None else spec.distance_m, facing=spec.facing,
                       stroke=stroke_span(spec.recording), onset=gesture_onset(spec.recording), windows=[], actions=[],
                       first_action_completed=False,
                       min_distance_m=float("nan"), contacts=0, dropped_frames=0, duration_s=0.0, sensing=sensing,
                       error=error)


def _run_in_worker(spec: TrialSpec) -> TrialRecord:
    assert _LOOP is not None and _CONFIG is not None and _RUN_DIR is not None, "worker not initialised"
    try:
        return _LOOP.run(spec, _CONFIG.trial, _observers(_CONFIG, _RUN_DIR, spec, _LOOP))
    except Exception as e:  # one broken trial (e.g. a physics warning) must not end a 150-trial run
        atomic_write_text(_RUN_DIR / "errors" / f"trial-{spec.index:04d}.txt", traceback.format_exc())
        return failed_trial(spec, f"{type(e).__name__}: {e}", _CONFIG.sensing)


def run_trials(config: GreeterConfig, specs: Sequence[TrialSpec], run: RunFolder, *, progress: bool = True,
               desc: str = "greeter") -> list[TrialRecord]:
    """Run the trials (in ``config.workers`` processes), rewriting the CSV after each one."""
    from tqdm import tqdm

    records: list[TrialRecord] = []
    bar = tqdm(total=len(specs), desc=desc, unit="trial", disable=not progress, dynamic_ncols=True)

    def done(record: TrialRecord) -> None:
        records.append(record)
        run.write_trials(records)
        rec = sum(r.recognition_correct for r in records)
        ok = sum(r.success for r in records)
        bar.set_postfix_str(f"recognized {rec}/{len(records)}  success {ok}/{len(records)}")
        bar.update(1)

    try:
        if config.workers == 1:
            _init_worker(config, run.path, threads=max(1, os.cpu_count() or 1))
            try:
                for spec in specs:
                    done(_run_in_worker(spec))
            finally:
                _close_worker()
        else:
            # spawn: no EGL context or torch thread pool is inherited; a dead worker raises
            # BrokenProcessPool here instead of hanging, and the finished trials stay on disk.
            with ProcessPoolExecutor(config.workers, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                                     initargs=(config, run.path, 1)) as pool:
                for future in as_completed([pool.submit(_run_in_worker, spec) for spec in specs]):
                    done(future.result())
    finally:
        bar.close()
    return sorted(records, key=lambda r: r.trial)


def _close_worker() -> None:
    global _LOOP
    if _LOOP is not None:
        _LOOP.close()
        _LOOP = None


def resolved_config(config: GreeterConfig, specs: Sequence[TrialSpec], recognizer_version: str, policy_params) -> dict:
    """The run's config as written to config.json."""
    d = asdict(config)
    d["gestures"] = list(config.gestures)
    d["policy"] = policy_params.to_dict() if hasattr(policy_params, "to_dict") else asdict(policy_params)
    d["policy_file"] = config.policy
    d["model_version"] = recognizer_version
    d["n_trials"] = len(specs)
    d["participants_ids"] = sorted({s.participant for s in specs})
    d["machine"] = describe_machine()
    d["command"] = " ".join(sys.argv)
    return d


def merge_rerun_parts(parts_dir: Path, out: Path) -> None:
    """Merge the per-trial .rrd files into one recording file (atomic)."""
    from scenarios.visualize import merge_rrd

    import shutil

    parts = sorted(parts_dir.glob("trial-*.rrd"))
    if parts:
        merge_rrd(parts, out)
        shutil.rmtree(parts_dir)   # the merged file holds every trial


def run_protocol(config: GreeterConfig, *, progress: bool = True, title: str = "Live closed-loop protocol (P5)",
                 scenario: str = "greeter") -> tuple[RunFolder, dict, list[TrialRecord]]:
    """Build the trials, run them, write the run folder; returns (folder, summary, records)."""
    recognizer = load_recognizer(config.checkpoint, config.backend)   # fail fast, before any trial is built
    params = load_policy_params(config.policy)
    if config.rerun:
        from sg.runtime.rerun_view import check_target
        check_target(config.rerun)   # a taken serve port: refused here, not in every trial (RerunTargetError)
    specs = build_specs(config)
    run = RunFolder(config.out, scenario)
    resolved = resolved_config(config, specs, str(getattr(recognizer, "version", "?")), params)
    run.write_config(resolved)
    del recognizer
    t0 = time.perf_counter()
    records = run_trials(config, specs, run, progress=progress, desc=scenario)
    resolved["wall_time_s"] = time.perf_counter() - t0
    run.write_config(resolved)
    if config.rerun:
        merge_rerun_parts(run.path / "rerun", Path(config.rerun))
    summary = run.finish(records, resolved, title)
    return run, summary, records


def add_protocol_args(p: argparse.ArgumentParser) -> None:
    """The flags of the trials themselves, shared by the greeter and the conditions table (``scenarios.conditions``)."""
    p.add_argument("--participants", type=int, default=5, help="number of pool participants (each pool has 5)")
    p.add_argument("--trials", type=int, default=3, help="trials per gesture per participant")
    p.add_argument("--gestures", nargs="+", action=NameList, default=list(ALL_CLASSES), metavar="NAME",
                   help="gestures to run, space- or comma-separated")
    p.add_argument("--seed", type=int, default=0, help="seed of placements, sensor noise and rendering; same seed, same run")
    p.add_argument("--workers", type=int, default=0,
                   help="worker processes (0: one per CPU core); trials are independent, results do not depend on it")
    p.add_argument("--sensing", choices=SENSING_MODES, default="rendered",
                   help="rendered: keypoints from the rendered head camera (depth/segmentation visibility + noise); "
                        "ground-truth: projected keypoints without occlusion or noise, to separate recognizer "
                        "errors from perception errors; pixels: MediaPipe Holistic on the rendered RGB (one person, "
                        "needs the pixels extra)")
    p.add_argument("--avatar", choices=AVATAR_KINDS, default="capsule",
                   help="what the camera sees of people: capsules, or skinned MakeHuman people (docs/sensing.md)")
    p.add_argument("--noise-model", choices=NOISE_MODELS, default="fitted",
                   help="rendered sensing: the noise fitted to MediaPipe (sim.calibrate), or the hand-set modelled noise")
    p.add_argument("--checkpoint", default=DEFAULT_CHECKPOINT, help="recognizer checkpoint (.safetensors with .json metadata)")
    p.add_argument("--backend", choices=("torch", "onnx", "auto"), default="torch",
                   help="recognizer inference: torch (PyTorch, as deployed in the paper), onnx (ONNX Runtime, faster "
                        "on CPU, needs onnxruntime), auto (onnx when installed)")
    p.add_argument("--policy-params", metavar="FILE", default=None,
                   help="ConservativeParams JSON (threshold, cooldown, approach distance; policies/params/ holds "
                        "paper.json and tuned.json); unset: the paper's values")
    p.add_argument("--pool", choices=("live", "lab", "adapt"), default="live",
                   help="participant pool of the generated trials: live (the protocol's, never used for training or "
                        "tuning), or lab / adapt to develop and tune on people the live table never sees")


def build_parser() -> argparse.ArgumentParser:
    """The CLI of the greeter protocol."""
    from sg.runtime.backends import POLICIES
    from sg.runtime.rerun_view import RERUN_HELP, rerun_target

    p = make_parser("python -m scenarios.greeter", "Run the paper's live closed-loop greeter protocol (P5, Table 5) in simulation: each live "
                    "participant performs each gesture several times in front of the simulated G1, whose rendered "
                    "head camera feeds the SocioGesture perception stack and the conservative controller. "
                    "The protocol and its metrics: docs/protocols.md.")
    p.add_argument("--scenario", metavar="NAME|FILE.toml", default=None,
                   help="the trials' conditions from a scenario file (docs/scenarios.md): placement, timing, scene, "
                        "props, lighting, bystanders, faults; a bare name is a shipped file "
                        f"({', '.join(shipped_scenarios())}), anything else a path. A flag given here wins over the "
                        "file's [protocol] value; unset: the paper's conditions")
    add_protocol_args(p)
    p.add_argument("--policy", metavar="NAME", default="conservative",
                   help=f"greeter policy, by its registry name ({', '.join(sorted(POLICIES))}; the harness runs "
                        "conservative); its parameters come from --policy-params FILE. A JSON file given here is "
                        "read as --policy-params FILE, the older spelling, with a warning")
    p.add_argument("--recordings", metavar="DIR", default=None,
                   help="run on the sg-recording/1 .npz files in DIR instead of the generated pool: each file's "
                        "label is its gesture, its participant field its participant, one trial per file; unset: "
                        "the generated --pool")
    p.add_argument("--rerun", metavar="spawn|serve|FILE.rrd", default=None, type=rerun_target,
                   help=f"{RERUN_HELP}; the harness adds the people's true 3-D skeletons and the robot's true pose "
                        "under world/ (ground truth), and slows the run; unset: none")
    p.add_argument("--video", action="store_true",
                   help="write the robot camera with overlays as one MP4 per trial under <run>/video/ (slows the run)")
    p.add_argument("--out", default="runs", help="root folder of run folders (a run writes <out>/greeter-<UTC time>/)")
    p.add_argument("--mine", action="store_true",
                   help="save uncertain segments (u > 0.3) with their RGB clips into <run>/segments via the SegmentMiner")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _policy_params(args: argparse.Namespace) -> str | None:
    """The --policy-params file, also when given the older way (``--policy FILE``); a ProtocolError otherwise."""
    from sg.runtime.backends import POLICIES

    if args.policy in POLICIES:
        if args.policy != "conservative":
            raise ProtocolError(f"--policy {args.policy}: scenarios.greeter runs the conservative policy only "
                                "(sg.hardware.deploy runs any registered one)")
        return args.policy_params
    if args.policy.endswith(".json") or Path(args.policy).is_file():
        if args.policy_params:
            raise ProtocolError(f"--policy {args.policy} and --policy-params {args.policy_params}: give the "
                                "parameter file once, as --policy-params FILE")
        print(f"warning: --policy FILE is the older spelling; use --policy-params {args.policy}", file=sys.stderr)
        return args.policy
    raise ProtocolError(f"--policy {args.policy}: not a registered policy ({', '.join(sorted(POLICIES))}); "
                        "controller parameters go in --policy-params FILE")


def config_from_args(args: argparse.Namespace, explicit: Collection[str] = frozenset()) -> GreeterConfig:
    """GreeterConfig from parsed CLI arguments; with ``--scenario``, the flags in ``explicit`` win over the file."""
    if args.workers < 0:
        raise ProtocolError(f"--workers must be >= 0 (0: one per CPU core), got {args.workers}")
    config = GreeterConfig(participants=args.participants, trials=args.trials, gestures=tuple(args.gestures),
                           seed=args.seed, workers=args.workers or os.cpu_count() or 1, sensing=args.sensing,
                           checkpoint=args.checkpoint, backend=args.backend, policy=_policy_params(args),
                           recordings=args.recordings, pool=args.pool, rerun=args.rerun, video=args.video,
                           out=args.out, mine=args.mine,
                           world=WorldConfig(avatar=args.avatar, noise_model=args.noise_model))
    if not args.scenario:
        return config
    config = apply_scenario(config, load_scenario(args.scenario), explicit)
    looks = {key: getattr(args, key) for key in ("avatar", "noise_model") if key in explicit}   # flags win
    return replace(config, world=replace(config.world, **looks)) if looks else config


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point."""
    args, explicit = explicit_options(build_parser(), argv)
    try:
        config = config_from_args(args, explicit)
        suffix = f", scenario {Path(config.scenario).stem}" if config.scenario else ""
        run, summary, _ = run_protocol(config, progress=not args.no_progress,
                                       scenario=f"greeter-{Path(config.scenario).stem}" if config.scenario else "greeter",
                                       title=f"Live closed-loop protocol (P5){suffix}")
    except (ProtocolError, CheckpointMissing) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except ValueError as e:  # bad input files (recordings, policy JSON) name themselves
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_table5(summary))
    resolved = json.loads((run.path / "config.json").read_text())
    print(fidelity_line(resolved))
    print(f"wall time: {resolved['wall_time_s']:.1f} s for {summary['trials']} trials with {config.workers} worker(s) "
          f"on {resolved['machine']}")
    if config.scenario:
        print(f"scenario: {config.scenario}")
    print(f"run folder: {run.path}  (config.json, trials.csv, summary.json, report.md)")
    if summary["errors"]:
        print(f"warning: {summary['errors']} trial(s) raised and count as failures; tracebacks in {run.path / 'errors'}",
              file=sys.stderr)
    if config.rerun:
        print(f"rerun recording: {config.rerun}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
