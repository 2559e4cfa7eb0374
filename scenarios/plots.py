"""Figures of the harness's protocols, written into their run folders and embedded in their reports.

Every function takes the data its protocol already has and writes one PNG atomically, headless
(Agg) and deterministic: a fixed size and dpi and no timestamp or software tag, so the same inputs
give the same bytes (``sg.recognition.plots.new_figure`` / ``save_png``).

- greeter (``scenarios.report.RunFolder.finish``): ``confusion_matrix`` (gesture x recognized label,
  gesture x first behaviour), ``success_vs_paper`` (per-class behaviour success beside the paper's
  Table 5), ``histogram`` (time to action, closest approach with the social distance marked);
- ``scenarios.latency``: ``latency_histograms`` (per module, per people count);
- ``scenarios.adaptation``: ``per_class_before_after`` (clip recall per class, base and fine-tuned);
- ``scenarios.tune``: ``tuning_front`` (behaviour success against safety violations, the front highlighted).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from sg.recognition.plots import COLORS, DPI, new_figure, no_data, save_png

__all__ = ["DPI", "confusion_matrix", "success_vs_paper", "histogram", "latency_histograms",
           "per_class_before_after", "tuning_front", "markdown_figures"]


def markdown_figures(figures: Sequence[tuple[str, str]], heading: str = "## Figures") -> str:
    """A Markdown section embedding ``(file name, caption)`` figures by relative links."""
    if not figures:
        return ""
    lines = [heading, ""]
    for name, caption in figures:
        lines += [f"![{Path(name).stem.replace('_', ' ')}]({name})", "", f"*{caption}*", ""]
    return "\n".join(lines)


def _short(label: str) -> str:
    return label.replace("_", " ")


def confusion_matrix(path: str | os.PathLike, counts: np.ndarray, rows: Sequence[str], cols: Sequence[str], *,
                     xlabel: str, ylabel: str = "performed gesture", title: str = "",
                     expected: Sequence[int | None] | None = None) -> Path:
    """A count matrix ``counts`` (len(rows), len(cols)) as a heatmap with the counts written in; each row
    normalised for colour. ``expected[i]`` (a column index or None) outlines the right answer of row ``i``."""
    counts = np.asarray(counts, dtype=np.int64).reshape(len(rows), len(cols))
    fig = new_figure(max(5.2, 2.6 + 0.62 * len(cols)), max(3.6, 2.0 + 0.42 * len(rows)))
    ax = fig.subplots()
    totals = counts.sum(axis=1, keepdims=True)
    frac = np.divide(counts, np.maximum(totals, 1), dtype=np.float64)
    im = ax.imshow(frac, cmap="Blues", vmin=0.0, vmax=1.0, aspect="auto")
    for i in range(len(rows)):
        for j in range(len(cols)):
            if counts[i, j]:
                ax.text(j, i, str(int(counts[i, j])), ha="center", va="center", fontsize=8,
                        color="white" if frac[i, j] > 0.6 else "black")
        j = None if expected is None else expected[i]
        if j is not None:
            ax.add_patch(_rect(j - 0.5, i - 0.5, color="tab:green"))
    ax.set_xticks(range(len(cols)))
    ax.set_xticklabels([_short(c) for c in cols], rotation=45, ha="right", fontsize=8)
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels([f"{_short(r)} ({int(n)})" for r, n in zip(rows, totals[:, 0])], fontsize=8)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel + " (trials)")
    ax.set_title(title or "trials per cell; colour: share of the row\ngreen: the right answer", fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.05, pad=0.02).set_label("share of the row", fontsize=8)
    if not rows or not cols:
        no_data(ax)
    return save_png(fig, path)


def _rect(x: float, y: float, color: str):
    from matplotlib.patches import Rectangle

    return Rectangle((x, y), 1.0, 1.0, fill=False, edgecolor=color, lw=2.0)


def success_vs_paper(path: str | os.PathLike, ours: Mapping[str, tuple[int, int]],
                     paper: Mapping[str, tuple[int, int]], title: str = "") -> Path:
    """Per-class behaviour success rate, ours beside the paper's: gesture -> (successes, trials)."""
    names = list(ours)
    fig = new_figure(2.0 + 0.75 * max(len(names), 2), 3.8)
    ax = fig.subplots()
    x = np.arange(len(names), dtype=np.float64)
    w = 0.38
    rate = lambda k, n: k / n if n else 0.0  # noqa: E731
    ours_r = [rate(*ours[g]) for g in names]
    paper_r = [rate(*paper[g]) if g in paper else 0.0 for g in names]
    ax.bar(x - w / 2, ours_r, width=w, color=COLORS[0], label="ours (simulation)")
    ax.bar(x + w / 2, paper_r, width=w, color="0.65", label="paper (G1, real robot)")
    for xi, g, r in zip(x, names, ours_r):
        ax.text(xi - w / 2, r + 0.02, f"{ours[g][0]}/{ours[g][1]}", ha="center", va="bottom", fontsize=7)
    for xi, g, r in zip(x, names, paper_r):
        if g in paper:
            ax.text(xi + w / 2, r + 0.02, f"{paper[g][0]}/{paper[g][1]}", ha="center", va="bottom", fontsize=7,
                    color="0.35")
    ax.set_xticks(x)
    ax.set_xticklabels([_short(g) for g in names], rotation=30, ha="right", fontsize=8)
    ax.set_ylim(0, 1.32)
    ax.set_yticks([0.0, 0.2, 0.4, 0.6, 0.8, 1.0])
    ax.set_ylabel("behaviour success")
    ax.set_title(title or "behaviour success per gesture", fontsize=9)
    ax.legend(loc="upper center", fontsize=8, ncol=2)
    ax.grid(alpha=0.3, axis="y")
    if not names:
        no_data(ax)
    return save_png(fig, path)


def _edges(values: np.ndarray, bins: int, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """Fixed-count bin edges over the data (and any marks), padded so a single value gets a visible bar."""
    lo = float(values.min()) if lo is None else lo
    hi = float(values.max()) if hi is None else hi
    if hi - lo < 1e-9:
        lo, hi = lo - 0.5, hi + 0.5
    pad = 0.02 * (hi - lo)
    return np.linspace(lo - pad, hi + pad, bins + 1)


def histogram(path: str | os.PathLike, groups: Mapping[str, Sequence[float]], *, xlabel: str, title: str = "",
              marks: Sequence[tuple[float, str]] = (), bins: int = 20,
              colors: Sequence[str] = ("tab:green", "tab:red", "tab:blue", "tab:orange")) -> Path:
    """A stacked histogram of the finite values of each group (label -> values, one colour each); ``marks``
    are (x, label) vertical lines (e.g. the social distance)."""
    data = {k: np.asarray([v for v in vals if v is not None and math.isfinite(v)], np.float64)
            for k, vals in groups.items()}
    fig = new_figure(6.0, 3.6)
    ax = fig.subplots()
    present = [v for v in data.values() if v.size]
    if present:
        allv = np.concatenate(present + [np.asarray([m for m, _ in marks], np.float64)])
        edges = _edges(allv, bins)
        labels = [f"{k} ({v.size})" for k, v in data.items()]
        ax.hist(list(data.values()), bins=edges, stacked=True, label=labels,
                color=[colors[i % len(colors)] for i in range(len(data))], alpha=0.85,
                edgecolor="white", lw=0.5)
        values = np.concatenate(present)
        ax.axvline(float(np.median(values)), color="0.2", ls=":", lw=1.2, label=f"median {np.median(values):.2f}")
    else:
        no_data(ax, "no values")
    for x, label in marks:
        ax.axvline(float(x), color="tab:purple", ls="--", lw=1.5, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("trials")
    ax.set_title(title, fontsize=9)
    ax.yaxis.get_major_locator().set_params(integer=True)
    if present or marks:
        ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    return save_png(fig, path)


def latency_histograms(path: str | os.PathLike, times: Mapping[int, Mapping[str, np.ndarray]],
                       modules: Sequence[str], titles: Mapping[str, str] | None = None, bins: int = 30,
                       title: str = "") -> Path:
    """Per-module histograms of per-frame times (seconds; drawn in ms), one colour per people count:
    ``times[n][module]`` as ``scenarios.latency.measure`` returns them."""
    titles = dict(titles or {})
    counts = sorted(times)
    cols = 3
    nrows = max(1, math.ceil(len(modules) / cols))
    fig = new_figure(11.0, 2.9 * nrows)
    axes = np.atleast_1d(fig.subplots(nrows, cols)).ravel()
    for ax, m in zip(axes, modules):
        series = {n: np.asarray(times[n][m], np.float64) * 1000.0 for n in counts if m in times[n]}
        series = {n: v[np.isfinite(v)] for n, v in series.items()}
        present = [v for v in series.values() if v.size]
        if not present:
            no_data(ax)
        else:
            allv = np.concatenate(present)
            hi = float(np.percentile(allv, 99.5))
            edges = _edges(allv, bins, lo=0.0, hi=max(hi, 1e-3))
            for k, (n, v) in enumerate(series.items()):
                if not v.size:
                    continue
                color = COLORS[k % len(COLORS)]
                ax.hist(np.clip(v, edges[0], edges[-1]), bins=edges, histtype="stepfilled", alpha=0.35,
                        color=color, edgecolor=color,
                        label=f"{n} person{'s' if n > 1 else ''}: median {np.median(v):.1f} ms")
                ax.axvline(float(np.median(v)), color=color, ls="--", lw=1.0)
            ax.legend(loc="upper right", fontsize=7)
        ax.set_title(titles.get(m, m), fontsize=9)
        ax.set_xlabel("ms per frame (last bin: >= p99.5)", fontsize=8)
        ax.set_ylabel("frames", fontsize=8)
        ax.grid(alpha=0.3)
    for ax in axes[len(modules):]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title, fontsize=9)
    return save_png(fig, path)


def per_class_before_after(path: str | os.PathLike, classes: Sequence[str], before: Mapping[str, float],
                           after: Mapping[str, float] | None, new: Sequence[str] = (), title: str = "",
                           labels: tuple[str, str] = ("base", "fine-tuned")) -> Path:
    """Per-class clip accuracy (recall) before and after adaptation; the classes in ``new`` are shaded
    (the base model cannot predict them). ``after`` None: only the base bars."""
    fig = new_figure(2.0 + 0.75 * max(len(classes), 2), 3.8)
    ax = fig.subplots()
    x = np.arange(len(classes), dtype=np.float64)
    w = 0.38

    def val(d, c) -> float:
        v = None if d is None else d.get(c)
        return float(v) if v is not None and math.isfinite(float(v)) else 0.0

    for i, c in enumerate(classes):
        if c in new:
            ax.axvspan(i - 0.5, i + 0.5, color="tab:orange", alpha=0.08, lw=0)
    ax.bar(x - w / 2, [val(before, c) for c in classes], width=w, color="0.6", label=labels[0])
    if after is not None:
        ax.bar(x + w / 2, [val(after, c) for c in classes], width=w, color=COLORS[0], label=labels[1])
    ax.set_xticks(x)
    ax.set_xticklabels([_short(c) + (" (new)" if c in new else "") for c in classes], rotation=30, ha="right",
                       fontsize=8)
    ax.set_ylim(0, 1.25)
    ax.set_yticks([0.0, 0.2, 0.4, 0.6, 0.8, 1.0])
    ax.set_ylabel("clip accuracy (recall)")
    ax.set_title(title or "per-class clip accuracy before and after adaptation", fontsize=9)
    ax.legend(loc="upper center", fontsize=8, ncol=2)
    ax.grid(alpha=0.3, axis="y")
    if not len(classes):
        no_data(ax)
    return save_png(fig, path)


def tuning_front(path: str | os.PathLike, success: Sequence[float], violations: Sequence[int],
                 front: Sequence[int], best: int | None = None, paper: int | None = 0, title: str = "") -> Path:
    """Behaviour success (x) against safety violations (y) of every candidate; ``front`` (candidate
    positions) joined and highlighted, ``best`` and ``paper`` marked."""
    s = np.asarray(success, np.float64)
    v = np.asarray(violations, np.float64)
    fig = new_figure(6.5, 4.2)
    ax = fig.subplots()
    if s.size:
        ax.scatter(s, v, s=14, color="0.55", alpha=0.5, lw=0, label=f"candidates ({s.size})")
        f = sorted(set(int(i) for i in front), key=lambda i: (s[i], v[i]))
        if f:   # the front is over success, violations and acted precision: its points, not a staircase
            ax.scatter(s[f], v[f], s=36, color="tab:red", zorder=3, label=f"front ({len(f)})")
        if paper is not None and 0 <= paper < s.size:
            ax.scatter([s[paper]], [v[paper]], s=90, marker="s", facecolor="none", edgecolor="black", lw=1.5,
                       zorder=4, label="paper's parameters")
        if best is not None and 0 <= best < s.size:
            ax.scatter([s[best]], [v[best]], s=160, marker="*", color="gold", edgecolor="black", lw=0.8,
                       zorder=5, label="best safe")
        ax.legend(loc="upper left", fontsize=8)
    else:
        no_data(ax)
    ax.set_xlabel("behaviour success")
    ax.set_ylabel("safety violations (trials)")
    ax.yaxis.get_major_locator().set_params(integer=True)
    ax.set_title(title or "every candidate; violations: stop -> approach + closer than the social distance",
                 fontsize=9)
    ax.grid(alpha=0.3)
    return save_png(fig, path)
