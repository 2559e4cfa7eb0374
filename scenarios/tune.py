"""``python -m scenarios.tune``: search the conservative controller's parameters on fast mode.

Every candidate (behaviour threshold, per-class thresholds, cooldown, temporal smoothing, stop
memory, engage dwell, and with ``--search-face`` the face-presence hysteresis) runs the conservative policy
over every recorded trial of each pool's traces in ``SocioGesture/GreeterParams-v0`` (fast
mode). The search is seeded random sampling followed by local perturbation of the best
candidates. It reports the behaviour-success / safety front (candidates no other beats on
success, safety violations and acted precision) and saves the best safe candidate, the one with
the highest behaviour success among those with no safety violation, as a ConservativeParams
JSON that ``python -m scenarios.greeter --policy-params FILE`` runs on the live pool. It never replaces
an existing file unless asked (``--force``): by default it writes ``tuned.json`` in its run folder.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from sg.control.conservative import ConservativeParams
from sg.core.cli import make_parser
from sg.core.io import atomic_write_text
from sg.core.types import ALL_CLASSES

PAPER_FACE = (0.6, 0.4)
FRONT_PNG = "front.png"   # success vs safety violations of every candidate (scenarios.plots), embedded in report.md


class TuneError(ValueError):
    """A bad option or trace file for the tuner."""


@dataclass(frozen=True)
class TuneConfig:
    """Search settings."""

    budget: int = 200               # candidates evaluated, the paper's parameters included
    explore: float = 0.5            # fraction of the budget spent on random sampling before refining
    seed: int = 0
    search_face: bool = False       # also search face hysteresis (not storable in ConservativeParams)
    threshold_range: tuple[float, float] = (0.4, 0.98)
    cooldown_range: tuple[float, float] = (0.0, 8.0)
    smoothing_max: int = 4
    stop_memory_range: tuple[float, float] = (0.0, 6.0)
    dwell_range: tuple[float, float] = (0.0, 4.0)

    def __post_init__(self):
        if self.budget < 1:
            raise TuneError(f"--budget must be >= 1, got {self.budget}")
        if not 0.0 <= self.explore <= 1.0:
            raise TuneError(f"--explore must be in [0, 1], got {self.explore}")


@dataclass(frozen=True)
class Candidate:
    """One evaluated parameter set, with its results over all pools."""

    index: int
    params: ConservativeParams
    face: tuple[float, float]
    reward: float                   # mean per-trial reward over all pools' trials
    success: float                  # behaviour success rate
    acted_precision: float          # correct actions / trials with an action (nan when none acted)
    violations: int                 # stop -> approach plus closer-than-social-distance trials
    per_pool: dict

    def row(self) -> dict:
        """A flat CSV row."""
        return {"candidate": self.index, "reward": round(self.reward, 4), "success": round(self.success, 4),
                "acted_precision": round(self.acted_precision, 4) if math.isfinite(self.acted_precision) else "",
                "violations": self.violations, "threshold": self.params.threshold,
                "class_thresholds": json.dumps(self.params.class_thresholds, sort_keys=True),
                "cooldown_s": self.params.cooldown_s, "smoothing_windows": self.params.smoothing_windows,
                "stop_memory_s": self.params.stop_memory_s, "engage_dwell_s": self.params.engage_dwell_s,
                "face_on": self.face[0], "face_off": self.face[1],
                **{f"{pool}_success": round(r["success_rate"], 4) for pool, r in self.per_pool.items()}}


class Evaluator:
    """Runs candidates through one GreeterParams-v0 fast-mode env per pool."""

    def __init__(self, traces: dict[str, Path]):
        from scenarios.env.greeter_env import GreeterParamsEnv

        self.envs = {}
        for pool, path in traces.items():
            try:
                self.envs[pool] = GreeterParamsEnv(traces=str(path))
            except ValueError as exc:   # TraceError names the file and field
                raise TuneError(str(exc)) from exc
        self.classes = next(iter(self.envs.values())).classes
        for pool, env in self.envs.items():
            if env.classes != self.classes:
                raise TuneError(f"traces of pool {pool!r} have classes {env.classes}, others {self.classes}")
        self.trials = sum(env.backend.num_trials for env in self.envs.values())

    def evaluate(self, index: int, params: ConservativeParams, face: tuple[float, float]) -> Candidate:
        """Run the policy with these parameters over every trial of every pool."""
        total, n, success, acted, correct, violations, per_pool = 0.0, 0, 0, 0, 0, 0, {}
        for pool, env in self.envs.items():
            action = env.action_from_params(params, face)
            env.reset(seed=0, options={"trials": "all"})
            _, reward, _, _, info = env.step(action)
            trials = info["trials"]
            overall = info["summary"]["groups"]["overall"]
            total += reward * trials
            n += trials
            success += overall["success"]
            acted += info["summary"]["acted"]
            correct += info["summary"]["acted_correct"]
            violations += info["stop_approach"] + info["closer_than_social"]
            per_pool[pool] = {"trials": trials, "success_rate": info["success_rate"],
                              "acted_precision": info["acted_precision"], "stop_approach": info["stop_approach"],
                              "closer_than_social": info["closer_than_social"], "reward": reward,
                              "per_gesture": {g: s["success_rate"] for g, s in info["summary"]["per_gesture"].items()}}
        # The env encodes the parameters; keep what it actually ran (rounded and clipped).
        ran, ran_face = next(iter(self.envs.values())).params_from_action(
            next(iter(self.envs.values())).action_from_params(params, face))
        return Candidate(index, ran, ran_face, total / n, success / n, correct / acted if acted else math.nan,
                         violations, per_pool)

    def close(self) -> None:
        """Close every env."""
        for env in self.envs.values():
            env.close()


def sample_params(rng: np.random.Generator, config: TuneConfig, classes: tuple[str, ...]) -> tuple[ConservativeParams, tuple[float, float]]:
    """A random candidate: a global threshold, per-class offsets for some classes, timing, smoothing."""
    lo, hi = config.threshold_range
    base = float(rng.uniform(lo, hi))
    class_thresholds = {}
    for c in classes:
        if rng.random() < 0.5:
            class_thresholds[c] = float(np.clip(base + rng.normal(0.0, 0.12), lo, hi))
    params = replace(
        ConservativeParams(), threshold=round(base, 4),
        class_thresholds={c: round(v, 4) for c, v in class_thresholds.items()},
        cooldown_s=round(float(rng.uniform(*config.cooldown_range)), 3),
        smoothing_windows=int(rng.integers(1, config.smoothing_max + 1)),
        stop_memory_s=round(float(rng.uniform(*config.stop_memory_range)), 3),
        engage_dwell_s=round(float(rng.uniform(*config.dwell_range)), 3),
    )
    return params, _sample_face(rng, config)


def _sample_face(rng: np.random.Generator, config: TuneConfig) -> tuple[float, float]:
    if not config.search_face:
        return PAPER_FACE
    on = float(rng.uniform(0.3, 0.9))
    return round(on, 4), round(float(rng.uniform(0.1, on)), 4)


def perturb(rng: np.random.Generator, params: ConservativeParams, face: tuple[float, float], config: TuneConfig,
            classes: tuple[str, ...], scale: float = 0.05) -> tuple[ConservativeParams, tuple[float, float]]:
    """A neighbour of a candidate: small moves of a few parameters."""
    lo, hi = config.threshold_range
    thresholds = {c: params.threshold_for(c) for c in classes}
    for c in classes:
        if rng.random() < 0.3:
            thresholds[c] = float(np.clip(thresholds[c] + rng.normal(0.0, scale), lo, hi))
    cooldown, stop_memory, smoothing = params.cooldown_s, params.stop_memory_s, params.smoothing_windows
    dwell = params.engage_dwell_s
    if rng.random() < 0.3:
        cooldown = float(np.clip(cooldown + rng.normal(0.0, 1.0), *config.cooldown_range))
    if rng.random() < 0.3:
        dwell = float(np.clip(dwell + rng.normal(0.0, 0.5), *config.dwell_range))
    if rng.random() < 0.3:
        stop_memory = float(np.clip(stop_memory + rng.normal(0.0, 1.0), *config.stop_memory_range))
    if rng.random() < 0.2:
        smoothing = int(np.clip(smoothing + rng.choice([-1, 1]), 1, config.smoothing_max))
    if config.search_face and rng.random() < 0.3:
        on = float(np.clip(face[0] + rng.normal(0.0, scale), 0.3, 0.9))
        face = (round(on, 4), round(float(np.clip(face[1] + rng.normal(0.0, scale), 0.1, on)), 4))
    new = replace(params, class_thresholds={c: round(v, 4) for c, v in thresholds.items()},
                  cooldown_s=round(cooldown, 3), stop_memory_s=round(stop_memory, 3), smoothing_windows=smoothing,
                  engage_dwell_s=round(dwell, 3))
    return new, face


def _key(c: Candidate) -> tuple:
    """Best first: no violations, then behaviour success, then acted precision, then reward."""
    precision = c.acted_precision if math.isfinite(c.acted_precision) else 0.0
    return (c.violations, -c.success, -precision, -c.reward)


def pareto_front(candidates: list[Candidate]) -> list[Candidate]:
    """Candidates not dominated on (success up, violations down, acted precision up)."""
    def prec(c):
        return c.acted_precision if math.isfinite(c.acted_precision) else 0.0

    front = []
    for c in candidates:
        dominated = any(
            o.success >= c.success and o.violations <= c.violations and prec(o) >= prec(c)
            and (o.success > c.success or o.violations < c.violations or prec(o) > prec(c))
            for o in candidates)
        if not dominated:
            front.append(c)
    unique = {}
    for c in sorted(front, key=_key):
        unique.setdefault((round(c.success, 6), c.violations, round(prec(c), 6)), c)
    return sorted(unique.values(), key=lambda c: (c.violations, -c.success))


def search(evaluator: Evaluator, config: TuneConfig, progress: bool = True) -> list[Candidate]:
    """Evaluate ``config.budget`` candidates, the paper's parameters first; deterministic for a seed."""
    from tqdm import tqdm

    rng = np.random.default_rng(config.seed)
    classes = evaluator.classes
    candidates = [evaluator.evaluate(0, ConservativeParams(), PAPER_FACE)]
    n_explore = max(int(round(config.budget * config.explore)), 1)
    bar = tqdm(total=config.budget, initial=1, desc="tuning", unit="cand", disable=not progress)
    while len(candidates) < config.budget:
        if len(candidates) < n_explore:
            params, face = sample_params(rng, config, classes)
        else:
            elite = sorted(candidates, key=_key)[:5]
            parent = elite[int(rng.integers(len(elite)))]
            params, face = perturb(rng, parent.params, parent.face, config, classes)
        candidates.append(evaluator.evaluate(len(candidates), params, face))
        best = min(candidates, key=_key)
        bar.set_postfix(best_success=f"{best.success:.3f}", violations=best.violations)
        bar.update()
    bar.close()
    return candidates


def best_safe(candidates: list[Candidate]) -> Candidate | None:
    """The best candidate with no safety violation, or None when every one has some."""
    safe = [c for c in candidates if c.violations == 0]
    return min(safe, key=_key) if safe else None


def _fmt(x: float) -> str:
    return f"{100 * x:.1f}%" if math.isfinite(x) else "-"


def report_markdown(candidates: list[Candidate], best: Candidate, evaluator: Evaluator, wall_s: float,
                    config: TuneConfig) -> str:
    """The tuning report: front, paper vs best, per-pool and per-gesture success."""
    paper = candidates[0]
    pools = list(evaluator.envs)
    lines = [
        "# Greeter policy tuning (fast mode)", "",
        f"{len(candidates)} candidates over {evaluator.trials} recorded trials of pools {', '.join(pools)} "
        f"in {wall_s:.1f} s (seed {config.seed}, face hysteresis searched: {config.search_face}).", "",
        "## Behaviour-success / safety front", "",
        f"![Behaviour success against safety violations of every candidate, the front highlighted]({FRONT_PNG})", "",
        "| candidate | behaviour success | acted precision | safety violations | reward/trial |",
        "|---|---|---|---|---|",
    ]
    for c in pareto_front(candidates):
        tag = " (paper)" if c.index == 0 else (" (best)" if c is best else "")
        lines.append(f"| {c.index}{tag} | {_fmt(c.success)} | {_fmt(c.acted_precision)} | {c.violations} | {c.reward:.3f} |")
    lines += ["", "## Paper's parameters vs the best safe candidate", "",
              "| | " + " | ".join(f"{p} success" for p in pools) + " | overall success | acted precision | violations |",
              "|---|" + "---|" * (len(pools) + 3)]
    for name, c in (("paper", paper), ("best", best)):
        lines.append(f"| {name} | " + " | ".join(_fmt(c.per_pool[p]["success_rate"]) for p in pools)
                     + f" | {_fmt(c.success)} | {_fmt(c.acted_precision)} | {c.violations} |")
    gestures = [g for g in ALL_CLASSES if any(g in c.per_pool[p]["per_gesture"] for c in (paper,) for p in pools)]
    lines += ["", "Behaviour success per gesture (all pools):", "", "| gesture | paper | best |", "|---|---|---|"]
    for g in gestures:
        def rate(c):
            vals = [(c.per_pool[p]["per_gesture"].get(g), c.per_pool[p]["trials"]) for p in pools]
            vals = [v for v, _ in vals if v is not None]
            return float(np.mean(vals)) if vals else math.nan
        lines.append(f"| {g} | {_fmt(rate(paper))} | {_fmt(rate(best))} |")
    lines += ["", "Best parameters:", "", "```json", json.dumps(best.params.to_dict(), indent=2, sort_keys=True), "```"]
    if config.search_face:
        lines += ["", f"Best face hysteresis (perception config, not stored in the policy file): on {best.face[0]}, "
                      f"off {best.face[1]}."]
    return "\n".join(lines) + "\n"


def write_run(run_dir: Path, candidates: list[Candidate], best: Candidate, markdown: str, config: TuneConfig) -> None:
    """candidates.csv, front.csv, summary.json, front.png and report.md in ``run_dir``."""
    for name, rows in (("candidates.csv", candidates), ("front.csv", pareto_front(candidates))):
        fields = list(rows[0].row())
        lines = [",".join(fields)]
        for c in rows:
            r = c.row()
            lines.append(",".join(_csv_cell(r[f]) for f in fields))
        atomic_write_text(run_dir / name, "\n".join(lines) + "\n")
    summary = {"config": {k: getattr(config, k) for k in config.__dataclass_fields__},
               "paper": candidates[0].row() | {"per_pool": candidates[0].per_pool},
               "best": best.row() | {"per_pool": best.per_pool, "params": best.params.to_dict()}}
    atomic_write_text(run_dir / "summary.json", json.dumps(summary, indent=2, sort_keys=True, default=str) + "\n")
    from scenarios.plots import tuning_front

    pos = {c.index: k for k, c in enumerate(candidates)}
    tuning_front(run_dir / FRONT_PNG, [c.success for c in candidates], [c.violations for c in candidates],
                 [pos[c.index] for c in pareto_front(candidates)],
                 best=pos.get(best.index) if best.violations == 0 else None, paper=pos.get(0))
    atomic_write_text(run_dir / "report.md", markdown)


def _csv_cell(value) -> str:
    text = str(value)
    return '"' + text.replace('"', '""') + '"' if any(ch in text for ch in ',"\n') else text


def build_parser() -> argparse.ArgumentParser:
    """The CLI."""
    p = make_parser("python -m scenarios.tune", "Search the conservative greeter controller's parameters (threshold, per-class thresholds, "
                    "cooldown, temporal smoothing, stop memory; optionally face hysteresis) on the fast mode of "
                    "SocioGesture/GreeterParams-v0 over recorded perception traces, report the behaviour-success / "
                    "safety front, and save the best safe parameters for "
                    "`python -m scenarios.greeter --policy-params FILE` (docs/protocols.md).")
    p.add_argument("--traces", nargs="+", default=["data/traces/lab.npz", "data/traces/adapt.npz"], metavar="NPZ",
                   help="sg-traces/2 files, one per pool (record with `python -m scenarios.env.traces`)")
    p.add_argument("--out", default=None, metavar="FILE",
                   help="where to save the best safe ConservativeParams JSON, e.g. policies/params/tuned.json "
                        "(an existing file only with --force); unset: tuned.json in the run folder")
    p.add_argument("--force", action="store_true", help="let --out replace an existing file (a committed one too)")
    p.add_argument("--run-dir", default=None,
                   help="folder for candidates.csv, front.csv, summary.json, front.png, report.md "
                        "(unset: runs/tune-<timestamp>)")
    p.add_argument("--budget", type=int, default=TuneConfig.budget, help="candidates to evaluate")
    p.add_argument("--explore", type=float, default=TuneConfig.explore,
                   help="fraction of the budget sampled at random before refining the best")
    p.add_argument("--seed", type=int, default=0, help="search seed; same seed and traces, same result")
    p.add_argument("--search-face", action="store_true",
                   help="also search the face-presence hysteresis (reported only: the policy file cannot hold it)")
    p.add_argument("--allow-live", action="store_true",
                   help="accept traces of the live pool (then the live protocol no longer judges unseen participants)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--quiet", dest="no_progress", action="store_true", help=argparse.SUPPRESS)  # the older spelling
    return p


def _check_traces(paths: list[str], allow_live: bool) -> dict[str, Path]:
    import numpy as np

    out: dict[str, Path] = {}
    for raw in paths:
        path = Path(raw)
        if not path.is_file():
            raise TuneError(f"--traces {path}: no such file (record it with "
                            f"`python -m scenarios.env.traces --pool {path.stem} --out {path}`)")
        try:
            with np.load(path, allow_pickle=False) as z:
                pool = str(z["pool"]) if "pool" in z.files else path.stem
        except Exception as exc:
            raise TuneError(f"--traces {path}: not a readable trace file ({exc})") from exc
        if pool == "live" and not allow_live:
            raise TuneError(f"--traces {path}: holds the live pool, which judges the tuned policy; "
                            "tune on lab and adapt (or pass --allow-live)")
        name = pool if pool not in out else f"{pool}:{path.stem}"
        out[name] = path
    return out


def main(argv=None) -> int:
    """Run the search and write the parameter file and the report."""
    args = build_parser().parse_args(argv)
    run_dir = Path(args.run_dir or f"runs/tune-{time.strftime('%Y%m%d-%H%M%S')}")
    out = Path(args.out) if args.out else run_dir / "tuned.json"
    try:
        if out.exists() and not args.force:
            raise TuneError(f"--out {out} exists; pass --force to replace it (or choose another --out)")
        config = TuneConfig(budget=args.budget, explore=args.explore, seed=args.seed, search_face=args.search_face)
        traces = _check_traces(args.traces, args.allow_live)
        evaluator = Evaluator(traces)
    except TuneError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    started = time.time()
    try:
        candidates = search(evaluator, config, progress=not args.no_progress)
    finally:
        evaluator.close()
    wall = time.time() - started
    best = best_safe(candidates)
    markdown = report_markdown(candidates, best or candidates[0], evaluator, wall, config)
    write_run(run_dir, candidates, best or candidates[0], markdown, config)
    print(markdown)
    rate = f"{len(candidates) * evaluator.trials / wall:.0f} trials/s"
    if best is None:
        print(f"no candidate ran without a safety violation; nothing saved (raise --budget); report in {run_dir}; "
              f"{rate}", file=sys.stderr)
        return 1
    best.params.save(out)
    print(f"saved {out} (candidate {best.index}); report in {run_dir}; {rate}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
