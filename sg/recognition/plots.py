"""Figures of training and evaluation: training curves and accuracy against masking.

Drawn headless (matplotlib's Agg backend) in the style of ``sg.recognition.calibration``'s
reliability diagram: a fixed figure size and dpi, no timestamp or software tag in the PNG, so the
same inputs give the same bytes. Every PNG is written atomically (``sg.core.io.atomic_output``).
The helpers ``new_figure`` and ``save_png`` are shared with the harness's figures
(``scenarios.plots``).

- ``training_curves``: ``sg.recognition.train`` writes ``training_curves.png`` beside the checkpoint
  from its per-epoch history (loss; train and validation accuracy).
- ``masking_curves``: ``sg.recognition.evaluate`` writes ``masking_curves.png`` beside ``eval.md`` /
  ``loso.md``: accuracy against the random masking ratio per training mode (clean at ratio 0), and the
  structured occlusions beside it.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Mapping, Sequence

from sg.core.io import atomic_output

DPI = 80
COLORS = ("tab:blue", "tab:red", "tab:green", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:gray")


def new_figure(width: float, height: float, dpi: int = DPI):
    """A matplotlib ``Figure`` of a fixed size on the Agg backend (no pyplot state involved)."""
    try:
        import matplotlib
    except ImportError:
        raise RuntimeError("figures need matplotlib: pip install matplotlib") from None
    matplotlib.use("Agg", force=True)
    from matplotlib.figure import Figure

    return Figure(figsize=(float(width), float(height)), dpi=int(dpi), layout="constrained")


def save_png(fig, path: str | os.PathLike) -> Path:
    """Write ``fig`` as a PNG atomically, without metadata that would change between runs; returns the path."""
    path = Path(path)
    with atomic_output(path, suffix=".png") as tmp:
        fig.savefig(str(tmp), format="png", metadata={"Software": None})
    return path


def no_data(ax, text: str = "no data") -> None:
    """Mark an empty panel."""
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.4")


def _num(x, default: float = math.nan) -> float:
    """``x`` as a float; ``default`` for None or a non-finite value."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return default
    return v if math.isfinite(v) else default


def _finite(values) -> list[tuple[int, float]]:
    return [(i, _num(v)) for i, v in values if math.isfinite(_num(v))]


def training_curves(path: str | os.PathLike, history: Sequence[Mapping], title: str = "") -> Path:
    """Loss and accuracy per epoch from ``sg.recognition.train``'s history rows
    (``epoch``, ``loss``, ``train_acc``, optional ``val_acc``)."""
    fig = new_figure(8.0, 3.5)
    lx, ax = fig.subplots(1, 2)
    rows = list(history)
    epochs = [int(r.get("epoch", k + 1)) for k, r in enumerate(rows)]
    loss = _finite((e, r.get("loss")) for e, r in zip(epochs, rows))
    if loss:
        lx.plot(*zip(*loss), color=COLORS[0], marker="o" if len(loss) < 30 else None, ms=3, lw=1.2)
    else:
        no_data(lx)
    lx.set_xlabel("epoch")
    lx.set_ylabel("training loss")
    lx.set_title("loss", fontsize=9)
    lx.grid(alpha=0.3)
    drawn = False
    for k, (key, name) in enumerate((("train_acc", "train"), ("val_acc", "validation"))):
        pts = _finite((e, r.get(key)) for e, r in zip(epochs, rows))
        if pts:
            drawn = True
            ax.plot(*zip(*pts), color=COLORS[k], marker="o" if len(pts) < 30 else None, ms=3, lw=1.2,
                    label=f"{name} (last {100 * pts[-1][1]:.1f}%)")
    if drawn:
        ax.legend(loc="lower right", fontsize=8)
    else:
        no_data(ax)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("epoch")
    ax.set_ylabel("accuracy")
    ax.set_title("accuracy", fontsize=9)
    ax.grid(alpha=0.3)
    from matplotlib.ticker import MaxNLocator

    for a in (lx, ax):
        a.xaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))
        if epochs:
            a.set_xlim(min(epochs) - 0.5, max(epochs) + 0.5)
    if title:
        fig.suptitle(title, fontsize=9)
    return save_png(fig, path)


def masking_curves(path: str | os.PathLike, table: Mapping[str, Mapping], columns: Mapping[str, tuple],
                   column_titles: Mapping[str, str] | None = None, mode_titles: Mapping[str, str] | None = None,
                   title: str = "") -> Path:
    """Accuracy against masking per training mode.

    ``table`` maps a mode to its row of ``sg.recognition.evaluate`` (``aggregate_loso`` or ``evaluate_model``):
    each column a ``{"mean", "std"}`` accuracy; an optional ``per_fold_clean`` (subject -> accuracy) adds the
    folds as dots at ratio 0. ``columns`` is ``evaluate.COLUMNS`` (name -> (mode, ratio)): the ``random``
    columns make the curve (clean at ratio 0), the other occlusions the bars on the right.
    """
    column_titles = dict(column_titles or {})
    mode_titles = dict(mode_titles or {})
    random_cols = sorted((c for c, (m, r) in columns.items() if m == "random" and r is not None),
                         key=lambda c: columns[c][1])
    clean_cols = [c for c, (m, _) in columns.items() if m is None]
    structured = [c for c, (m, _) in columns.items() if m is not None and m != "random"]
    fig = new_figure(9.0, 3.8)
    cx, bx = fig.subplots(1, 2, gridspec_kw={"width_ratios": [3, 2]})
    modes = list(table)
    for k, mode in enumerate(modes):
        entry, color = table[mode], COLORS[k % len(COLORS)]
        pts = [(0.0, entry[c]) for c in clean_cols[:1] if c in entry]
        pts += [(float(columns[c][1]), entry[c]) for c in random_cols if c in entry]
        pts = [(x, _num(e.get("mean")), _num(e.get("std"), 0.0)) for x, e in pts if math.isfinite(_num(e.get("mean")))]
        if pts:
            xs, ys, es = zip(*pts)
            cx.errorbar(xs, ys, yerr=es, color=color, marker="o", ms=4, lw=1.2, capsize=3,
                        label=mode_titles.get(mode, mode))
        folds = [_num(v) for _, v in sorted(dict(entry.get("per_fold_clean") or {}).items()) if math.isfinite(_num(v))]
        if folds:
            offset = (k - (len(modes) - 1) / 2) * 0.008
            cx.scatter([offset] * len(folds), folds, s=10, color=color, alpha=0.45, zorder=3)
    if modes:
        cx.legend(loc="lower left", fontsize=8)
    else:
        no_data(cx)
    cx.set_xticks([0.0] + [float(columns[c][1]) for c in random_cols])
    cx.set_xticklabels(["clean"] + [f"{100 * columns[c][1]:.0f}%" for c in random_cols])
    cx.set_xlim(-0.05, max([0.1] + [float(columns[c][1]) for c in random_cols]) + 0.05)
    cx.set_ylim(0, 1.02)
    cx.set_xlabel("random joint masking ratio")
    cx.set_ylabel("accuracy")
    cx.set_title("accuracy vs masking (mean ± std; dots: folds, clean)", fontsize=9)
    cx.grid(alpha=0.3)
    width = 0.8 / max(1, len(modes))
    for k, mode in enumerate(modes):
        entry = table[mode]
        vals = [_num(entry.get(c, {}).get("mean"), 0.0) for c in structured]
        errs = [_num(entry.get(c, {}).get("std"), 0.0) for c in structured]
        xs = [i + (k - (len(modes) - 1) / 2) * width for i in range(len(structured))]
        bx.bar(xs, vals, width=width, yerr=errs, capsize=2, color=COLORS[k % len(COLORS)], alpha=0.85,
               label=mode_titles.get(mode, mode))
    if structured:
        bx.set_xticks(range(len(structured)))
        bx.set_xticklabels([column_titles.get(c, c) for c in structured], fontsize=8)
    if not modes or not structured:
        no_data(bx)
    bx.set_ylim(0, 1.02)
    bx.set_ylabel("accuracy")
    bx.set_title("structured occlusions", fontsize=9)
    bx.grid(alpha=0.3, axis="y")
    if title:
        fig.suptitle(title, fontsize=9)
    return save_png(fig, path)
