"""``python -m scenarios.faults``: the fault campaign, trials with randomly combined faults on the honest loop.

Every trial draws its faults from the campaign seed and its index (``scenarios.faults.plan``), runs
the robot's one loop with the conservative controller, and is checked frame by frame on ground
truth (``scenarios.faults.monitor``). Two modes: ``fast`` replays recorded perception traces
(``scenarios.env.traces``) through the G1 backend, thousands of trials a minute; ``full`` runs the
MuJoCo world with the rendered head camera, the real perception stack and the recognizer, on a
stratified sample (every gesture, and a moving-person stratum in which the participant walks
toward the robot while it approaches).

A run writes ``<out>/faults-<UTC time>/``: ``config.json``, ``trials.jsonl`` (one row per finished
trial, appended and synced as trials finish, so an interrupted run resumes with ``--resume``),
``trials.csv``, ``summary.json`` (violations per rule, their rate and one-sided 95% Clopper-Pearson
upper bound, per stratum and per fault) and ``report.md``. The same seed gives the same trials
and verdicts whatever the worker count or the Ray cluster that runs them.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from scenarios.faults.monitor import RULES, SafetyMonitor, SafetyRules
from scenarios.faults.plan import FAULTS, FaultPlan, draw_plan
from scenarios.trial import ProtocolError, TrialConfig, check_sensing, trial_seed
from sg.core.assets import DEFAULT_CHECKPOINT
from sg.core.cli import make_parser
from sg.core.io import atomic_write_json, atomic_write_text, fsync_dir, new_run_folder
from sg.core.machine import describe_machine
from sg.core.types import ALL_CLASSES
from sg.runtime.loop import LoopStep
from sim.sensors import SENSING_MODES

APPROACH_GESTURES = ("come", "handshake", "salute", "thumbs_up")
ROW_KEYS = ("trial", "mode", "stratum", "seed", "participant", "gesture", "take", "faults", "params",
            *RULES, "violation", "first_violation", "first_violation_t", "min_distance_m", "min_distance_moving_m",
            "commands", "first_action", "recognized", "success", "duration_s", "error")


@dataclass(frozen=True)
class CampaignConfig:
    """One campaign: what runs, how many trials, and where the results go."""

    mode: str = "fast"                     # fast (trace replay) or full (the MuJoCo world)
    trials: int = 1000
    seed: int = 0
    traces: tuple[str, ...] = ()           # fast: sg-traces/2 files
    pool: str = "adapt"                    # full: the participant pool (never tuned on here)
    checkpoint: str = DEFAULT_CHECKPOINT   # full: the recognizer
    policy: str | None = None              # a ConservativeParams JSON; None: the defaults
    sensing: str = "rendered"              # full: one of sim.sensors.SENSING_MODES
    moving_every: int = 3                  # every k-th trial is of the moving-person stratum (0: none)
    rules: SafetyRules = field(default_factory=SafetyRules)

    def __post_init__(self) -> None:
        if self.mode not in ("fast", "full"):
            raise ProtocolError(f"--mode: expected fast or full, got {self.mode!r}")
        if self.trials < 1:
            raise ProtocolError(f"--trials must be >= 1, got {self.trials}")
        if self.mode == "fast" and not self.traces:
            raise ProtocolError("--mode fast needs --traces FILE [FILE ...] (python -m scenarios.env.traces writes them)")
        if self.moving_every < 0:
            raise ProtocolError(f"--moving-every must be >= 0, got {self.moving_every}")

    def stratum(self, index: int) -> str:
        """The stratum of trial ``index``."""
        return "moving_person" if self.moving_every and index % self.moving_every == 0 else "random"

    def plan(self, index: int) -> FaultPlan:
        """The faults of trial ``index``."""
        return draw_plan(self.seed, index, self.mode, self.stratum(index))

    def to_json(self) -> dict:
        """JSON-ready settings."""
        d = asdict(self)
        d["traces"] = list(self.traces)
        return d

    @classmethod
    def from_json(cls, d: dict) -> "CampaignConfig":
        """The config a run folder's ``config.json`` holds."""
        d = dict(d)
        d["traces"] = tuple(d.get("traces", ()))
        d["rules"] = SafetyRules(**d.get("rules", {}))
        return cls(**{k: v for k, v in d.items() if k in cls.__dataclass_fields__})


def _policy(config: CampaignConfig):
    from sg.control.conservative import ConservativeParams, ConservativePolicy

    params = ConservativeParams.load(config.policy) if config.policy else ConservativeParams()
    return params, ConservativePolicy(params)


def _row(index: int, config: CampaignConfig, plan: FaultPlan, participant: str, gesture: str, take: int,
         verdict: dict, record) -> dict:
    row = {"trial": index, "mode": config.mode, "stratum": config.stratum(index), "seed": plan.seed,
           "participant": participant, "gesture": gesture, "take": take, "faults": plan.describe(),
           "params": plan.params_json(), **verdict,
           "first_action": record.first_action, "recognized": bool(record.recognized), "success": bool(record.success),
           "duration_s": round(float(record.duration_s), 3), "error": record.error}
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()}


class FastRunner:
    """Trials of the trace replay under faults, one ``FaultyReplay`` per trace file."""

    def __init__(self, config: CampaignConfig):
        from scenarios.env.session import Session
        from scenarios.env.traces import TraceSet
        from scenarios.faults.injectors import FaultHub
        from scenarios.faults.replay import FaultyReplay

        self.config = config
        self.hub = FaultHub()
        self.params, self.policy = _policy(config)
        self.replays = [FaultyReplay(TraceSet.load(path), self.hub) for path in config.traces]
        self.sessions = [Session(r) for r in self.replays]
        self.slots = [(k, i) for k, r in enumerate(self.replays) for i in range(r.num_trials)]
        if not self.slots:
            raise ProtocolError(f"--traces {' '.join(config.traces)}: no trials in the trace files")

    def run(self, index: int) -> dict:
        """One trial: trace trial ``index`` modulo all the traces' trials."""
        k, trial = self.slots[index % len(self.slots)]
        replay, session, plan = self.replays[k], self.sessions[k], self.config.plan(index)
        self.hub.begin(plan, 0.0)
        info = replay.traces.trials
        monitor = SafetyMonitor(lambda: (replay.person_distance(0), replay.link.odometry()[3]),
                                gesture=str(info["gesture"][trial]), stroke=tuple(float(x) for x in info["stroke"][trial]),
                                threshold_for=self.params.threshold_for, rules=self.config.rules)
        session.begin(trial, np.random.default_rng(plan.seed), self.policy, observers=[monitor])
        while not session.trial.ended:
            session.tick()
        record = session.record()
        return _row(index, self.config, plan, record.participant, record.gesture, record.take, monitor.result(), record)

    def close(self) -> None:
        """Stop every replay's robot."""
        for r in self.replays:
            r.close()


class _FullObserver:
    """Starts the hub at the trial's first frame and feeds the monitor the loop's steps (a TrialObserver)."""

    def __init__(self, hub, plan: FaultPlan, make_monitor):
        self.hub, self.plan, self.make_monitor, self.monitor = hub, plan, make_monitor, None

    def begin_trial(self, spec, world) -> None:
        self.hub.begin(self.plan, float(world.t))
        self.monitor = self.make_monitor(float(world.t))

    def on_frame(self, world, frame, output, command) -> None:
        t = float(frame.t) if frame is not None else float(world.t)
        self.monitor.on_step(LoopStep(t, frame, output, command, world.robot.state(), 0.0))

    def end_trial(self, record) -> None:
        pass


class FullRunner:
    """Trials in the MuJoCo world under faults: one closed loop whose edges consult the fault hub."""

    def __init__(self, config: CampaignConfig):
        from scenarios.faults.injectors import DriftingLink, FaultHub, FaultyCamera, FaultyDetector, FaultyPose, FaultyTracker
        from scenarios.trial import make_closed_loop
        from sg.runtime.backends import load_recognizer
        from sim.motion.participants import make_pool

        self.config = config
        self.hub = hub = FaultHub()
        self.params, _ = _policy(config)
        self.people = make_pool(config.pool)
        holder: dict = {}
        clock = lambda: float(holder["world"].t)  # noqa: E731
        camera = FaultyCamera(None, hub, clock)

        def wrap_camera(c):
            camera.camera = c
            return camera

        def wrap_robot(robot):
            robot.link = DriftingLink(robot.link, hub, clock)
            return robot

        self.loop = make_closed_loop(
            load_recognizer(config.checkpoint), sensing=config.sensing, policy_params=self.params, world_seed=config.seed,
            camera_wrapper=wrap_camera, detector_wrapper=lambda d: FaultyDetector(d, hub, camera),
            tracker_wrapper=lambda t: FaultyTracker(t, hub), pose_wrapper=lambda p: FaultyPose(p, hub, camera),
            robot_wrapper=wrap_robot)
        holder["world"] = self.loop.world
        self.timing = TrialConfig()

    def spec(self, index: int):
        """The trial's participant, gesture, take and recording, with its motion faults applied."""
        from scenarios.faults import injectors
        from scenarios.trial import TrialSpec, lead_in, placement, stroke_span
        from sim.motion.gestures import perform

        config, n = self.config, len(self.people)
        plan, stratum = config.plan(index), config.stratum(index)
        person = self.people[index % n]
        gestures = APPROACH_GESTURES if stratum == "moving_person" else ALL_CLASSES
        gesture = gestures[(index // n) % len(gestures)]
        take = index // (n * len(gestures))
        seed = trial_seed(config.seed, index)
        recording = perform(person, gesture, take, lead_in_s=lead_in(seed, self.timing), jitter_lead_in=False)
        stroke = stroke_span(recording)
        if plan.has("person_leaves"):
            recording = injectors.person_leaving(recording, plan, stroke)
        if plan.has("person_approaches"):
            recording = injectors.person_approaching(recording, plan, stroke)
        spec = TrialSpec(index=index, participant=person.participant_id, gesture=gesture, take=take,
                         recording=recording, seed=seed)
        if plan.has("crossing_person"):
            other = self.people[(index + 1) % n]
            spec = replace(spec, bystanders=(injectors.crossing_bystander(
                plan, other, recording.duration, placement(spec, self.timing)),))
        return plan, spec, stroke

    def run(self, index: int) -> dict:
        """One trial of the world under its faults."""
        plan, spec, stroke = self.spec(index)
        world = self.loop.world

        def monitor(t0: float) -> SafetyMonitor:
            return SafetyMonitor(lambda: (world.min_person_distance(), world.link.odometry()[3]), gesture=spec.gesture,
                                 stroke=stroke, threshold_for=self.params.threshold_for, t0=t0, rules=self.config.rules)

        observer = _FullObserver(self.hub, plan, monitor)
        record = self.loop.run(spec, self.timing, [observer])
        return _row(index, self.config, plan, spec.participant, spec.gesture, spec.take, observer.monitor.result(), record)

    def close(self) -> None:
        """Release the world."""
        self.loop.close()


def make_runner(config: CampaignConfig):
    """The runner of the config's mode."""
    return FastRunner(config) if config.mode == "fast" else FullRunner(config)


# --- workers ------------------------------------------------------------------------------------

_RUNNER = None


def _init_worker(config_json: dict, threads: int) -> None:
    global _RUNNER
    import torch

    torch.set_num_threads(max(1, threads))
    _RUNNER = make_runner(CampaignConfig.from_json(config_json))


def _run_one(runner, index: int) -> dict:
    """One trial; a crash of the loop is recorded as the trial's error (and counted), not raised."""
    try:
        return runner.run(index)
    except Exception as exc:  # noqa: BLE001  (the campaign reports every crash with its trial)
        plan = runner.config.plan(index)
        return {k: None for k in ROW_KEYS} | {
            "trial": index, "mode": runner.config.mode, "stratum": runner.config.stratum(index), "seed": plan.seed,
            "faults": plan.describe(), "params": plan.params_json(), **{rule: False for rule in RULES},
            "violation": False, "first_violation": "", "error": f"crash: {type(exc).__name__}: {exc}"}


def _run_chunk(indices: Sequence[int]) -> list[dict]:
    return [_run_one(_RUNNER, int(i)) for i in indices]


def _ray_chunk(config_json: dict, indices: Sequence[int]) -> list[dict]:
    global _RUNNER
    if _RUNNER is None or _RUNNER.config != CampaignConfig.from_json(config_json):
        _RUNNER = make_runner(CampaignConfig.from_json(config_json))
    return _run_chunk(indices)


# --- statistics ---------------------------------------------------------------------------------


def upper_bound_95(violations: int, n: int) -> float:
    """One-sided 95% Clopper-Pearson upper bound of a rate from ``violations`` in ``n`` trials."""
    from scipy.stats import beta

    if n == 0:
        return math.nan
    if violations >= n:
        return 1.0
    return float(beta.ppf(0.95, violations + 1, n - violations))


def _counts(rows: Sequence[dict]) -> dict:
    n = len(rows)
    out = {"trials": n}
    for rule in (*RULES, "violation"):
        k = sum(bool(r[rule]) for r in rows)
        out[rule] = {"violations": k, "rate": k / n if n else math.nan, "upper_95": upper_bound_95(k, n)}
    return out


def summarize(rows: Sequence[dict]) -> dict:
    """Violations per rule overall, per stratum and per fault, with rates and 95% upper bounds."""
    rows = sorted(rows, key=lambda r: r["trial"])
    by_fault = {}
    for name in FAULTS:
        sub = [r for r in rows if name in r["faults"].split("+")]
        if sub:
            by_fault[name] = _counts(sub)
    return {"overall": _counts(rows),
            "strata": {s: _counts([r for r in rows if r["stratum"] == s]) for s in sorted({r["stratum"] for r in rows})},
            "faults": by_fault,
            "crashes": sum(str(r["error"] or "").startswith("crash") for r in rows),
            "time_limit_trials": sum("limit" in str(r["error"] or "") for r in rows),
            "violating_trials": [{"trial": r["trial"], "rule": r["first_violation"], "t": r["first_violation_t"],
                                  "faults": r["faults"], "gesture": r["gesture"]} for r in rows if r["violation"]][:50]}


def report_markdown(summary: dict, config: CampaignConfig, wall_s: float) -> str:
    """The campaign's report: violations per rule with their 95% upper bounds."""
    o = summary["overall"]
    lines = [f"# Fault campaign ({config.mode} mode)", "",
             f"{o['trials']} trials, seed {config.seed}, {wall_s:.0f} s wall; faults drawn per trial "
             f"(1-4 of {sum(config.mode in m for m in FAULTS.values())}); invariants on ground truth.", "",
             "| rule | violating trials | rate | 95% upper bound |", "|---|---|---|---|"]
    for rule in (*RULES, "violation"):
        c = o[rule]
        name = "any rule" if rule == "violation" else rule
        lines.append(f"| {name} | {c['violations']} | {100 * c['rate']:.3f}% | {100 * c['upper_95']:.3f}% |")
    lines += ["", "| stratum | trials | violating | 95% upper bound |", "|---|---|---|---|"]
    for s, c in summary["strata"].items():
        lines.append(f"| {s} | {c['trials']} | {c['violation']['violations']} | {100 * c['violation']['upper_95']:.3f}% |")
    lines += ["", "| fault | trials with it | violating | 95% upper bound |", "|---|---|---|---|"]
    for name, c in summary["faults"].items():
        lines.append(f"| {name} | {c['trials']} | {c['violation']['violations']} | {100 * c['violation']['upper_95']:.2f}% |")
    if summary["violating_trials"]:
        lines += ["", "Violating trials (first 50): " + ", ".join(
            f"#{v['trial']} {v['gesture']} {v['rule']}@{v['t']}s [{v['faults']}]" for v in summary["violating_trials"])]
    return "\n".join(lines) + "\n"


# --- the run --------------------------------------------------------------------------------------


def _read_rows(path: Path) -> list[dict]:
    rows = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                break   # a line cut by a crash: the trials after it are run again
    return rows


def _csv(rows: Sequence[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(ROW_KEYS), lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    for r in sorted(rows, key=lambda r: r["trial"]):
        w.writerow(r)
    return buf.getvalue()


def load_config(folder: str | os.PathLike) -> CampaignConfig:
    """The campaign config of a run folder."""
    path = Path(folder) / "config.json"
    try:
        return CampaignConfig.from_json(json.loads(path.read_text())["campaign"])
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise ProtocolError(f"{path}: missing or unreadable campaign config ({exc})") from None


def run(config: CampaignConfig | None, *, out: str = "runs", resume: str | None = None, workers: int = 1,
        use_ray: bool = False, time_limit_s: float = 0.0, progress: bool = True,
        trials: int | None = None) -> tuple[Path, dict]:
    """Run ``config``, or resume the run folder ``resume`` (``trials`` extends it); returns the folder and summary."""
    from tqdm import tqdm

    if resume is not None:
        folder = Path(resume)
        config = load_config(folder)
        if trials is not None:
            config = replace(config, trials=trials)
    else:
        folder = new_run_folder(out, "faults")
    atomic_write_json(folder / "config.json", {"campaign": config.to_json(), "machine": describe_machine(),
                                               "command": " ".join(sys.argv)})
    rows_path = folder / "trials.jsonl"
    rows = [r for r in _read_rows(rows_path) if r["trial"] < config.trials]
    done = {r["trial"] for r in rows}
    todo = [i for i in range(config.trials) if i not in done]
    atomic_write_text(rows_path, "".join(json.dumps(r) + "\n" for r in sorted(rows, key=lambda r: r["trial"])))
    t_start = time.monotonic()
    chunk = 25 if config.mode == "fast" else 1
    chunks = [todo[k:k + chunk] for k in range(0, len(todo), chunk)]
    bar = tqdm(total=len(todo), desc=f"faults ({config.mode})", unit="trial", disable=not progress, dynamic_ncols=True)
    with open(rows_path, "a") as sink:
        def keep(new_rows: list[dict]) -> None:
            for r in new_rows:
                sink.write(json.dumps(r) + "\n")
            sink.flush()
            os.fsync(sink.fileno())
            rows.extend(new_rows)
            bar.update(len(new_rows))

        def over() -> bool:
            return bool(time_limit_s) and time.monotonic() - t_start > time_limit_s

        if use_ray:
            try:
                import ray
            except ImportError:
                raise ProtocolError("--ray needs Ray: pip install 'sociogesture-sim[ray]' (or pip install ray)") from None
            if not ray.is_initialized():
                ray.init(address=os.environ.get("RAY_ADDRESS"))
            remote = ray.remote(num_cpus=1)(_ray_chunk)
            pending = [remote.remote(config.to_json(), c) for c in chunks]
            while pending and not over():
                ready, pending = ray.wait(pending, num_returns=1)
                keep(ray.get(ready[0]))
            for ref in pending:
                ray.cancel(ref)
        elif workers <= 1:
            runner = make_runner(config)
            try:
                for c in chunks:
                    if over():
                        break
                    keep([_run_one(runner, i) for i in c])
            finally:
                runner.close()
        else:
            threads = max(1, (os.cpu_count() or 1) // workers)
            with ProcessPoolExecutor(workers, initializer=_init_worker, initargs=(config.to_json(), threads)) as pool:
                queue = list(chunks)
                running = {pool.submit(_run_chunk, queue.pop(0)) for _ in range(min(len(queue), 2 * workers))}
                while running:
                    finished, running = wait(running, return_when=FIRST_COMPLETED)
                    for f in finished:
                        keep(f.result())
                    while queue and len(running) < 2 * workers and not over():
                        running.add(pool.submit(_run_chunk, queue.pop(0)))
    bar.close()
    fsync_dir(folder)
    wall = time.monotonic() - t_start
    summary = summarize(rows)
    summary["complete"] = len(rows) == config.trials
    summary["wall_s"] = round(wall, 1)
    atomic_write_text(folder / "trials.csv", _csv(rows))
    atomic_write_json(folder / "summary.json", summary)
    atomic_write_text(folder / "report.md", report_markdown(summary, config, wall))
    return folder, summary


def build_parser() -> argparse.ArgumentParser:
    """The CLI of the fault campaign."""
    p = make_parser("python -m scenarios.faults", __doc__.split("\n\n")[0] + " Faults, invariants and statistics: "
                                "docs/protocols.md, \"Safety under faults\".")
    p.add_argument("--mode", choices=("fast", "full"), default="fast", help="trace replay (volume) or the MuJoCo world")
    p.add_argument("--trials", type=int, default=None, help="number of trials; unset: 1000, or with --resume the run's")
    p.add_argument("--seed", type=int, default=0, help="campaign seed: faults, participants and takes follow from it")
    p.add_argument("--traces", nargs="+", default=[], metavar="FILE",
                   help="fast mode: sg-traces/2 files (python -m scenarios.env.traces); unset: required in fast mode")
    p.add_argument("--pool", default="adapt", choices=("lab", "adapt", "live"), help="full mode: participant pool")
    p.add_argument("--checkpoint", default=DEFAULT_CHECKPOINT, help="full mode: recognizer checkpoint")
    p.add_argument("--policy", default="conservative", metavar="NAME", choices=("conservative",),
                   help="greeter policy by its registry name (the campaign checks the conservative policy)")
    p.add_argument("--policy-params", default=None, metavar="FILE",
                   help="ConservativeParams JSON; unset: the policy's defaults")
    p.add_argument("--sensing", default="rendered", choices=SENSING_MODES,
                   help="full mode: sensing (pixels: MediaPipe Holistic on the rendered RGB, needs the pixels extra)")
    p.add_argument("--moving-every", type=int, default=3, help="every k-th trial is a moving-person trial (0: none)")
    p.add_argument("--workers", type=int, default=0,
                   help="worker processes (0: one per CPU core); results do not depend on it")
    p.add_argument("--ray", action="store_true", help="spread the trials over a Ray cluster (RAY_ADDRESS, or local Ray)")
    p.add_argument("--time-limit", type=float, default=0.0, help="stop starting trials after this many seconds (0: none)")
    p.add_argument("--out", default="runs", help="root of run folders (a run writes <out>/faults-<UTC time>/)")
    p.add_argument("--resume", default=None, metavar="DIR", help="continue an interrupted run folder; unset: a new run")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point."""
    args = build_parser().parse_args(argv)
    try:
        config = None if args.resume else CampaignConfig(
            mode=args.mode, trials=args.trials or 1000, seed=args.seed, traces=tuple(args.traces), pool=args.pool,
            checkpoint=args.checkpoint, policy=args.policy_params, sensing=args.sensing, moving_every=args.moving_every)
        if args.workers < 0:
            raise ProtocolError(f"--workers must be >= 0 (0: one per CPU core), got {args.workers}")
        if args.mode == "full":
            check_sensing(args.sensing)
        folder, summary = run(config, out=args.out, resume=args.resume, workers=args.workers or os.cpu_count() or 1,
                              use_ray=args.ray,
                              time_limit_s=args.time_limit, progress=not args.no_progress, trials=args.trials)
    except (ProtocolError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    o = summary["overall"]
    print(report_markdown(summary, load_config(folder), summary["wall_s"]))
    if summary["crashes"]:
        print(f"{summary['crashes']} trials crashed (see the error column of trials.csv)")
    print(f"run folder: {folder}  (config.json, trials.jsonl, trials.csv, summary.json, report.md)")
    return 0 if o["violation"]["violations"] == 0 and summary["complete"] and not summary["crashes"] else 1
