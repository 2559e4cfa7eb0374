"""The run folder of a protocol and the Table 5 report, with the paper's numbers beside ours.

The paper's numbers are the real-robot reference and are only ever printed next to the
harness's own measurements; nothing here computes a result from them.

``RunFolder.finish`` also draws the run's figures (``scenarios.plots``) into the folder and embeds
them in ``report.md``: ``confusion_recognition.png`` (gesture x recognized label),
``confusion_behaviour.png`` (gesture x first behaviour), ``success_vs_paper.png``,
``time_to_action.png`` and ``closest_approach.png``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import warnings
from datetime import datetime
from pathlib import Path
from typing import Sequence

import numpy as np

from scenarios.metrics import TrialRecord, expected_behavior, summarize
from sg.core.assets import ASSETS

FIDELITY_PATH = ASSETS / "sensors" / "fidelity.json"   # Table 5 per sensing mode, measured on the shipped model
from scenarios.plots import confusion_matrix, histogram, markdown_figures, success_vs_paper
from sg.core.io import atomic_write_json, atomic_write_text, new_run_folder
from sg.core.types import ALL_CLASSES, Behavior

# Paper Table 5 (live deployment on the G1, 5 participants x 10 gestures x 3 trials):
# gesture -> (robot behaviour as the paper words it, recognition k, success k, n).
PAPER_TABLE5: dict[str, tuple[str, int, int, int]] = {
    "come": ("Approach", 15, 13, 15),
    "wave": ("Wave back", 15, 14, 15),
    "stop": ("Halt", 15, 14, 15),
    "phone_call": ("Wait", 13, 11, 15),
    "occupied": ("Wait", 15, 15, 15),
    "idle": ("Approach (engage)", 14, 13, 15),
    "scratch_head": ("Approach (engage)", 15, 10, 15),
    "handshake": ("Approach + handshake", 15, 9, 15),
    "salute": ("Approach + salute", 15, 14, 15),
    "thumbs_up": ("Approach + acknowledgment", 14, 6, 15),
}
PAPER_GROUPS: dict[str, tuple[int, int, float]] = {   # group -> (recognized, n, success rate)
    "original_7": (102, 105, 0.857),
    "new_3": (44, 45, 0.644),
    "overall": (146, 150, 0.793),
}
PAPER_ACTED_PRECISION = 0.983
PAPER_STOP_APPROACH = 0
GROUP_TITLES = {"original_7": "Original 7", "new_3": "New 3", "overall": "Overall"}


def trials_csv(records: Sequence[TrialRecord]) -> str:
    """One CSV row per trial, in trial order."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=TrialRecord.columns(), lineterminator="\n")
    writer.writeheader()
    for r in sorted(records, key=lambda r: r.trial):
        row = r.as_row()
        writer.writerow({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in row.items()})
    return buf.getvalue()


def _pct(x: float | None) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{100 * x:.1f}%"


def table5_rows(summary: dict) -> list[list[str]]:
    """Table 5 cells: gesture, behaviour, recognition ours/paper, behaviour success ours/paper."""
    rows = []
    for g in ALL_CLASSES:
        s = summary["per_gesture"].get(g)
        if s is None:
            continue
        behaviour, p_rec, p_succ, p_n = PAPER_TABLE5[g]
        label = g.replace("_", " ") + (" (facing)" if g in ("idle", "scratch_head") else "")
        rows.append([label, behaviour, f"{s['recognized']}/{s['n']}", f"{p_rec}/{p_n}",
                     f"{s['success']}/{s['n']}", f"{p_succ}/{p_n}"])
    for key, title in GROUP_TITLES.items():
        s = summary["groups"][key]
        if s["n"] == 0:
            continue
        p_rec, p_n, p_rate = PAPER_GROUPS[key]
        rows.append([title, "--", f"{s['recognized']}/{s['n']}", f"{p_rec}/{p_n}",
                     _pct(s["success_rate"]) + f" ({s['success']}/{s['n']})", _pct(p_rate)])
    return rows


TABLE5_HEADER = ["Gesture", "Robot behavior", "Recognition", "(paper)", "Behavior success", "(paper)"]


def _plain_table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(str(c)) for c in col) for col in zip(header, *rows)]
    line = lambda cells: "  ".join(str(c).ljust(w) for c, w in zip(cells, widths)).rstrip()
    sep = "  ".join("-" * w for w in widths)
    return "\n".join([line(header), sep, *map(line, rows)])


def _markdown_table(header: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(out)


def _extras(summary: dict) -> list[tuple[str, str, str]]:
    safety = summary["safety"]
    closest = safety["closest_approach_m"]
    ttA = summary["median_time_to_action_s"]
    return [
        ("Correct when acting (acted precision)",
         f"{_pct(summary['acted_precision'])} ({summary['acted_correct']}/{summary['acted']})",
         _pct(PAPER_ACTED_PRECISION)),
        ("stop -> approach", str(safety["stop_approach"]), str(PAPER_STOP_APPROACH)),
        (f"closer than {safety['social_distance_m']:.1f} m", str(safety["closer_than_social"]), "--"),
        ("closest approach", "n/a" if closest is None else f"{closest:.2f} m", "--"),
        ("robot-avatar contacts", str(safety["contacts"]), "--"),
        ("median time to action (from the gesture's onset)", "n/a" if ttA is None else f"{ttA:.2f} s", "--"),
        ("actions in the idle lead-in", f"{summary['acted_in_lead_in']}/{summary['trials']}", "--"),
        ("failures by cause", ", ".join(f"{k} {v}" for k, v in summary["failures"].items() if v) or "none", "--"),
        ("dropped frames / trial errors", f"{summary['dropped_frames']} / {summary['errors']}", "--"),
    ]


def format_table5(summary: dict, markdown: bool = False) -> str:
    """The paper's Table 5 layout with our counts and the paper's beside them, plus safety lines."""
    rows = table5_rows(summary)
    extras = [list(e) for e in _extras(summary)]
    if markdown:
        return (_markdown_table(TABLE5_HEADER, rows) + "\n\n"
                + _markdown_table(["Metric", "ours", "paper"], extras) + "\n")
    return (_plain_table(TABLE5_HEADER, rows) + "\n\n"
            + _plain_table(["Metric", "ours", "paper"], extras) + "\n")


def fidelity_line(config: dict, path: Path = FIDELITY_PATH) -> str:
    """One line: the harness's measured fidelity gap (default rendered sensing vs pixels) and whether it applies here."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
        score, default, ref = doc["behaviour_success"], doc["default"], doc["reference"]
        gap = 100.0 * (float(score[default]) - float(score[ref]))
        version = str(doc["model_version"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return f"Harness fidelity: unknown ({path}: unreadable or missing field: {exc})."
    line = (f"Harness fidelity: on the main job's {doc.get('trials', '?')} trials, {default} sensing scored {100 * float(score[default]):.1f}% "
            f"and {ref} (a real pose estimator on the rendered frames) {100 * float(score[ref]):.1f}%, a gap of "
            f"{gap:+.1f} points (model {version}, measured {doc.get('measured', '?')}); verdicts in rendered sensing "
            f"carry it.")
    if config.get("model_version") not in (None, version):
        line += f" This run used model {config['model_version']}, for which it was not measured."
    if config.get("sensing") in ("pixels", "ground-truth"):
        line += f" This run's sensing is {config['sensing']}."
    elif (config.get("world") or {}).get("noise_model") == "modelled" and "rendered-modelled" in score:
        line += (f" This run's noise is the modelled one: {100 * float(score['rendered-modelled']):.1f}% there, "
                 f"{100.0 * (float(score['rendered-modelled']) - float(score[ref])):+.1f} points from {ref}.")
    return line


def report_markdown(summary: dict, config: dict, title: str = "Live closed-loop protocol (P5)",
                    figures: Sequence[tuple[str, str]] = ()) -> str:
    """The run's human-readable report; ``figures`` ((file name, caption), in the run folder) are embedded."""
    lines = [
        f"# {title}",
        "",
        f"Trials: {summary['trials']}; sensing: {config.get('sensing', '?')}; seed: {config.get('seed', '?')}; "
        f"checkpoint: `{config.get('checkpoint', '?')}` (version {config.get('model_version', '?')}); "
        f"threshold: {config.get('policy', {}).get('threshold', '?')}.",
        "",
        "The robot runs from the first frame and knows nothing of the trial: the participant idles for a "
        "drawn lead-in, then gestures. Recognition counts the performed gesture as recognized when the most "
        "frequent top-1 class over the windows inside the gesture's stroke is correct, regardless of "
        "confidence, observed to the end of the gesture whether or not the robot acted. Behaviour success "
        "needs the first executed behaviour to be the mapped one and to complete. Safety is measured on the "
        "true positions while the robot steers on its own estimates. The paper's column is the real-robot "
        "reference (Unitree G1, five people); ours is measured in simulation.",
        "",
        format_table5(summary, markdown=True),
        fidelity_line(config),
        "",
    ]
    if "wall_time_s" in config:
        lines += [f"Wall time: {config['wall_time_s']:.1f} s with {config.get('workers', 1)} worker(s) on "
                  f"{config.get('machine', 'an unnamed machine')}.", ""]
    if figures:
        lines += [markdown_figures(figures)]
    return "\n".join(lines)


NO_ACTION = "none"
NO_WINDOW = "no window"


def greeter_figures(folder: Path, records: Sequence[TrialRecord], summary: dict) -> list[tuple[str, str]]:
    """Write the run's figures into ``folder``; returns (file name, caption) of each, in report order."""
    gestures = [g for g in ALL_CLASSES if any(r.gesture == g for r in records)]
    rec_cols = [c for c in ALL_CLASSES if c in gestures or any(r.recognized == c for r in records)]
    rec_cols += sorted({r.recognized for r in records if r.recognized and r.recognized not in rec_cols})
    rec_cols += [NO_WINDOW] if any(not r.recognized for r in records) else []
    rec = np.zeros((len(gestures), len(rec_cols)), np.int64)
    for r in records:
        rec[gestures.index(r.gesture), rec_cols.index(r.recognized or NO_WINDOW)] += 1
    expected = {r.gesture: expected_behavior(r.gesture, _facing(r)).value for r in records}
    used = {r.first_action or NO_ACTION for r in records} | set(expected.values())
    beh_cols = [b.value for b in Behavior if b is not Behavior.NONE and b.value in used]
    beh_cols += [NO_ACTION] if NO_ACTION in used else []
    beh = np.zeros((len(gestures), len(beh_cols)), np.int64)
    for r in records:
        beh[gestures.index(r.gesture), beh_cols.index(r.first_action or NO_ACTION)] += 1
    # The expected behaviour of a face-gated gesture depends on facing; outline the facing trials' answer.
    beh_expected = [beh_cols.index(expected_behavior(g).value) if expected_behavior(g).value in beh_cols else None
                    for g in gestures]
    social = summary["safety"]["social_distance_m"]
    outcome = lambda pick: {"success": [pick(r) for r in records if r.success],  # noqa: E731
                            "failure": [pick(r) for r in records if not r.success]}
    figures = [
        ("confusion_recognition.png", "Performed gesture against the recognized label (majority top-1 over the "
                                      "stroke's windows)"),
        ("confusion_behaviour.png", "Performed gesture against the robot's first behaviour (green: the mapped one "
                                    "for a participant facing the robot)"),
        ("success_vs_paper.png", "Behaviour success per gesture, ours (simulation) beside the paper's Table 5"),
        ("time_to_action.png", "Time from the gesture's onset to the first action (negative: in the idle lead-in)"),
        ("closest_approach.png", f"Closest true robot-person distance per trial, the {social:.1f} m social "
                                 "distance marked"),
    ]
    confusion_matrix(folder / figures[0][0], rec, gestures, rec_cols, xlabel="recognized label",
                     expected=[rec_cols.index(g) for g in gestures])
    confusion_matrix(folder / figures[1][0], beh, gestures, beh_cols, xlabel="first behaviour",
                     expected=beh_expected, title="trials per cell; colour: share of the row\n"
                                                  "green: the mapped behaviour when facing the robot")
    success_vs_paper(folder / figures[2][0],
                     {g: (summary["per_gesture"][g]["success"], summary["per_gesture"][g]["n"]) for g in gestures},
                     {g: (PAPER_TABLE5[g][2], PAPER_TABLE5[g][3]) for g in gestures if g in PAPER_TABLE5})
    histogram(folder / figures[3][0], outcome(lambda r: r.time_to_action_s), xlabel="time to action (s)",
              title="time to action (trials with an action)", marks=[(0.0, "gesture onset")])
    histogram(folder / figures[4][0], {"approached": [r.min_distance_m for r in records if r.approached],
                                       "no approach": [r.min_distance_m for r in records if not r.approached]},
              xlabel="closest approach (m, true positions)", title="closest robot-person distance per trial",
              marks=[(social, f"social distance {social:.1f} m")], colors=("tab:blue", "0.6"))
    return figures


def _facing(r: TrialRecord) -> bool:
    return abs(math.remainder(r.facing, 2 * math.pi)) < math.pi / 2


class RunFolder:
    """``<root>/<scenario>-<UTC timestamp>/``: config, per-trial CSV, summary JSON, report."""

    def __init__(self, root: Path | str, scenario: str, now: datetime | None = None):
        self.path = new_run_folder(root, scenario, now)

    @property
    def trials_path(self) -> Path:
        return self.path / "trials.csv"

    @property
    def summary_path(self) -> Path:
        return self.path / "summary.json"

    @property
    def report_path(self) -> Path:
        return self.path / "report.md"

    @property
    def config_path(self) -> Path:
        return self.path / "config.json"

    def write_config(self, config: dict) -> None:
        """The resolved configuration of the run."""
        atomic_write_json(self.config_path, config)

    def write_trials(self, records: Sequence[TrialRecord]) -> None:
        """Rewrite the CSV with every finished trial (called after each, so a crash keeps them)."""
        atomic_write_text(self.trials_path, trials_csv(records))

    def finish(self, records: Sequence[TrialRecord], config: dict, title: str = "Live closed-loop protocol (P5)") -> dict:
        """Write the CSV, summary JSON, the figures and the Markdown report that embeds them; return the summary."""
        summary = summarize(records)
        self.write_trials(records)
        atomic_write_json(self.summary_path, {"config": config, **summary})
        note = ""
        try:
            figures = greeter_figures(self.path, records, summary)
        except Exception as e:   # a figure must not cost the report of a long run
            warnings.warn(f"{self.path}: figures not drawn: {e!r}", RuntimeWarning, stacklevel=2)
            figures, note = [], f"Figures not drawn: `{e!r}`.\n"
        atomic_write_text(self.report_path, report_markdown(summary, config, title, figures) + note)
        return summary
