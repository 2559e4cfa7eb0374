"""Confidence calibration of the recognizer: temperature scaling, ECE and reliability diagrams.

The recognizer's softmax confidences are over-confident (a greeter threshold of 0.7 means
nothing when every window scores 0.99+). Temperature scaling (Guo et al., 2017) divides the
fused logits by one scalar ``T`` fitted on held-out validation windows by minimising their
negative log-likelihood; argmax (and so accuracy) is unchanged, only the confidences move.
``sg.recognition.train`` fits ``T`` on its validation split at the end of training and stores it in the
checkpoint metadata (``temperature``, ``calibration``); ``sg.recognition.recognizer.Recognizer`` divides the
fused logits and the two auxiliary heads' logits by it (torch and ONNX backends alike). A
checkpoint without ``temperature`` means ``T = 1``.

Expected calibration error (ECE): 15 equal-width confidence bins over [0, 1]; ECE is the
window-weighted mean over bins of |accuracy - mean confidence| (top-1 confidence, top-1
correctness). The reliability diagram plots per-bin accuracy against confidence.

    python -m sg.recognition.calibrate --checkpoint model.safetensors --data data/lab.npz --subjects lab09,lab10
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

N_BINS = 15
T_BOUNDS = (0.05, 20.0)      # the search interval of the fitted temperature
T_VALID = (1e-2, 1e2)        # what a checkpoint may hold


def _log_softmax(logits: np.ndarray) -> np.ndarray:
    z = np.asarray(logits, np.float64)
    z = z - z.max(axis=-1, keepdims=True)
    return z - np.log(np.exp(z).sum(axis=-1, keepdims=True))


def softmax(logits: np.ndarray, temperature: float = 1.0) -> np.ndarray:
    """Softmax of ``logits / temperature`` along the last axis (float64)."""
    return np.exp(_log_softmax(np.asarray(logits, np.float64) / float(temperature)))


def nll(logits: np.ndarray, labels: np.ndarray, temperature: float = 1.0) -> float:
    """Mean negative log-likelihood of ``labels`` under ``softmax(logits / T)``."""
    labels = np.asarray(labels, np.int64)
    if len(labels) == 0:
        return float("nan")
    lp = _log_softmax(np.asarray(logits, np.float64) / float(temperature))
    return float(-lp[np.arange(len(labels)), labels].mean())


def fit_temperature(logits: np.ndarray, labels: np.ndarray, bounds: tuple[float, float] = T_BOUNDS) -> float:
    """The temperature minimising validation NLL (bounded 1-D search over log T)."""
    from scipy.optimize import minimize_scalar

    logits = np.asarray(logits, np.float64)
    labels = np.asarray(labels, np.int64)
    if logits.ndim != 2 or len(labels) != len(logits) or len(labels) == 0:
        raise ValueError(f"fit_temperature: need (N, K) logits and N labels, got {logits.shape} and {labels.shape}")
    if not np.all(np.isfinite(logits)):
        raise ValueError("fit_temperature: logits contain NaN or infinite values")
    lo, hi = math.log(bounds[0]), math.log(bounds[1])
    res = minimize_scalar(lambda s: nll(logits, labels, math.exp(s)), bounds=(lo, hi), method="bounded",
                          options={"xatol": 1e-5})
    return float(math.exp(res.x))


@dataclass(frozen=True)
class Reliability:
    """Per-bin statistics of top-1 confidence against top-1 correctness."""

    edges: np.ndarray        # (B + 1,)
    count: np.ndarray        # (B,) windows per bin
    accuracy: np.ndarray     # (B,) NaN for an empty bin
    confidence: np.ndarray   # (B,) NaN for an empty bin
    ece: float
    n: int

    def to_dict(self) -> dict:
        """JSON-ready (empty bins as null)."""
        def clean(a):
            return [None if not np.isfinite(x) else round(float(x), 6) for x in a]
        return {"bins": len(self.count), "count": [int(c) for c in self.count], "accuracy": clean(self.accuracy),
                "confidence": clean(self.confidence), "ece": float(self.ece), "n": int(self.n)}


def reliability(probs: np.ndarray, labels: np.ndarray, bins: int = N_BINS) -> Reliability:
    """Equal-width binning of top-1 confidence (bin k holds (k/B, (k+1)/B]; confidence 0 goes to bin 0)."""
    probs = np.asarray(probs, np.float64)
    labels = np.asarray(labels, np.int64)
    if probs.ndim != 2 or len(labels) != len(probs):
        raise ValueError(f"reliability: need (N, K) probabilities and N labels, got {probs.shape} and {labels.shape}")
    conf = probs.max(axis=1) if len(probs) else np.zeros((0,))
    correct = (probs.argmax(axis=1) == labels).astype(np.float64) if len(probs) else np.zeros((0,))
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.ceil(conf * bins).astype(np.int64) - 1, 0, bins - 1)
    count = np.bincount(which, minlength=bins).astype(np.int64)
    acc_sum = np.bincount(which, weights=correct, minlength=bins)
    conf_sum = np.bincount(which, weights=conf, minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        acc = np.where(count > 0, acc_sum / np.maximum(count, 1), np.nan)
        mc = np.where(count > 0, conf_sum / np.maximum(count, 1), np.nan)
    n = int(len(labels))
    ece = float(np.sum(np.abs(acc_sum - conf_sum)) / n) if n else float("nan")
    return Reliability(edges, count, acc, mc, ece, n)


def expected_calibration_error(probs: np.ndarray, labels: np.ndarray, bins: int = N_BINS) -> float:
    """ECE with ``bins`` equal-width bins (top-1 confidence vs top-1 accuracy)."""
    return reliability(probs, labels, bins).ece


def reliability_diagram(path: str | os.PathLike, labels: np.ndarray, curves: Sequence[tuple[str, np.ndarray]],
                        bins: int = N_BINS, title: str = "") -> None:
    """Write a reliability diagram PNG: per-bin accuracy vs confidence for each (name, probs) curve,
    and a histogram of top-1 confidence below. Deterministic (Agg backend, no timestamps)."""
    try:
        import matplotlib
    except ImportError:
        raise RuntimeError("the reliability diagram needs matplotlib: pip install matplotlib") from None
    matplotlib.use("Agg", force=True)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.0, 6.0), dpi=80)
    ax, hx = fig.subplots(2, 1, gridspec_kw={"height_ratios": [3, 1]}, sharex=True)
    ax.plot([0, 1], [0, 1], color="0.6", ls="--", lw=1, label="perfect calibration")
    width = 1.0 / bins
    colors = ("tab:red", "tab:blue", "tab:green", "tab:orange")
    for k, (name, probs) in enumerate(curves):
        r = reliability(probs, labels, bins)
        centers = r.edges[:-1] + width / 2
        ok = r.count > 0
        ax.plot(r.confidence[ok], r.accuracy[ok], marker="o", ms=4, lw=1.2, color=colors[k % len(colors)],
                label=f"{name} (ECE {100 * r.ece:.2f}%)")
        hx.bar(centers + (k - (len(curves) - 1) / 2) * width / max(1, len(curves)), r.count / max(1, r.n),
               width=width / max(1, len(curves)), color=colors[k % len(colors)], alpha=0.8)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_ylabel("accuracy")
    ax.set_title(title or "reliability (top-1, 15 bins)", fontsize=9)
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    hx.set_xlabel("confidence")
    hx.set_ylabel("fraction")
    hx.set_yscale("log")
    fig.tight_layout()
    fig.savefig(str(path), format="png", metadata={"Software": None})


def dataset_logits(model, dataset, features=None, batch_size: int = 256) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fused, body and hand logits (N, K) float64 of a model on a window dataset (clean views)."""
    from sg.recognition.features import FeatureConfig, as_tensor, derive_channels, normalize

    features = features or FeatureConfig()
    layout = model.layout
    body, hands = normalize(as_tensor(dataset.body), as_tensor(dataset.hands), features)
    face = as_tensor(dataset.face)
    was = model.training
    model.eval()
    outs: list[list[np.ndarray]] = [[], [], []]
    with torch.inference_mode():
        for s in range(0, len(dataset), batch_size):
            sl = slice(s, s + batch_size)
            feats = derive_channels(body[sl], hands[sl], face[sl], layout, features)
            for k, x in enumerate(model(*feats)):
                outs[k].append(x.float().numpy().astype(np.float64))
    model.train(was)
    k = model.num_classes
    return tuple(np.concatenate(o) if o else np.zeros((0, k)) for o in outs)  # type: ignore[return-value]


def crossfit_ece(logits: np.ndarray, labels: np.ndarray, groups: np.ndarray, bins: int = N_BINS) -> dict | None:
    """Out-of-sample check of the fit: for each group (subject), T fitted on the other groups' windows
    is applied to this group's; returns the pooled ECE/NLL and the per-group temperatures (None for < 2 groups)."""
    groups = np.asarray(groups).astype(str)
    names = sorted(set(groups.tolist()))
    if len(names) < 2:
        return None
    logits = np.asarray(logits, np.float64)
    labels = np.asarray(labels, np.int64)
    probs = np.zeros_like(logits)
    temps, lp = {}, np.zeros(len(labels))
    for g in names:
        m = groups == g
        t = fit_temperature(logits[~m], labels[~m])
        temps[g] = t
        probs[m] = softmax(logits[m], t)
        lp[m] = _log_softmax(logits[m] / t)[np.arange(int(m.sum())), labels[m]]
    return {"ece": reliability(probs, labels, bins).ece, "nll": float(-lp.mean()), "temperature_fitted_without": temps}


def calibrate_logits(logits: np.ndarray, labels: np.ndarray, bins: int = N_BINS, groups: np.ndarray | None = None
                     ) -> dict:
    """Fit T on (logits, labels) and report NLL/ECE before and after, accuracy, counts; with ``groups``
    (subjects) also the leave-one-group-out ECE of the fit (``crossfit``)."""
    labels = np.asarray(labels, np.int64)
    t = fit_temperature(logits, labels)
    before, after = reliability(softmax(logits), labels, bins), reliability(softmax(logits, t), labels, bins)
    return {"temperature": t, "ece_before": before.ece, "ece_after": after.ece,
            "nll_before": nll(logits, labels), "nll_after": nll(logits, labels, t),
            "accuracy": float((np.asarray(logits).argmax(1) == labels).mean()), "windows": int(len(labels)),
            "bins": bins, "mean_confidence_before": float(softmax(logits).max(1).mean()),
            "mean_confidence_after": float(softmax(logits, t).max(1).mean()),
            "reliability_before": before.to_dict(), "reliability_after": after.to_dict(),
            "crossfit": crossfit_ece(logits, labels, groups, bins) if groups is not None else None}


def calibrate_model(model, val, features=None, *, subjects: Sequence[str] | None = None,
                    diagram: str | os.PathLike | None = None, title: str = "") -> dict:
    """Fit the fused-logit temperature of ``model`` on the validation windows ``val``.

    Returns the metadata block to store: ``temperature`` and ``calibration`` (ECE/NLL before and
    after, the validation subjects, window count and dataset hash; ``crossfit``: the ECE when each
    subject's windows get the T fitted on the other subjects, an out-of-sample check of the fit). Optionally writes the
    reliability diagram (before and after) to ``diagram``.
    """
    fused, _, _ = dataset_logits(model, val, features)
    report = calibrate_logits(fused, val.label, groups=val.subject)
    t = report["temperature"]
    if diagram is not None:
        reliability_diagram(diagram, val.label, [("T = 1", softmax(fused)), (f"T = {t:.3f}", softmax(fused, t))],
                            title=title)
    subjects = sorted(set(val.subject.tolist())) if subjects is None else list(subjects)
    calibration = {k: v for k, v in report.items() if k != "temperature"}
    calibration.update(method="temperature scaling of the fused logits (NLL, bounded search over log T); the same T "
                              "divides the body and hand heads' logits",
                       val_subjects=subjects, val_dataset_sha256=val.sha256())
    return {"temperature": t, "calibration": calibration}
