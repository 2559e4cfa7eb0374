"""Recognizer benchmarks (``python -m sg.recognition.bench``) and the constructed gesture dataset they use.

Measures, on this machine: inference latency of the ``paper`` model for one window and for 3
tracks batched, side by side for eager float32, eager bf16 autocast, TorchScript, torch.compile
and ONNX Runtime; and training throughput in windows per second with the clean + corrupted
views (the occlusion_aug objective, the training step of ``sg.recognition.train``), float32 and
bf16, for the model's own unit layout and for the same units as pyskl writes them (the naive
reference, ``sg.recognition.reference_layout``), timed in the same run.

``synthetic_dataset`` builds a learnable window dataset in pixel space: each class is a
distinct right-arm trajectory (visible to the body stream) together with a distinct hand shape
and orientation (visible to the hand stream), with per-subject size, position, tempo and
noise. Tests use it to check learning, the shuffled-label control and occlusion robustness.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from sg.core.machine import describe_machine

from sg.core.cli import make_parser
from sg.core.skeleton import HRI_LAYOUT, BodyHandLayout
from sg.recognition.windows import WindowDataset, slice_windows

# Upper-body template (units of about a head height; x right, y down), COCO 0..10 order.
_BODY11 = np.array([
    [0.0, -1.6], [0.1, -1.7], [-0.1, -1.7], [0.2, -1.65], [-0.2, -1.65],
    [0.5, -1.2], [-0.5, -1.2], [0.6, -0.6], [-0.6, -0.6], [0.6, 0.0], [-0.6, 0.0],
], np.float32)
# Hand template relative to the wrist: 5 fingers of 4 joints fanning out from the palm.
_FINGER_ANGLES = np.linspace(-0.9, 0.9, 5)


def _hand(wrist: np.ndarray, angle: np.ndarray, spread: float, curl: np.ndarray, size: float) -> np.ndarray:
    """(F, 2) wrist, (F,) orientation -> (F, 21, 2) hand joints."""
    f = wrist.shape[0]
    pts = np.zeros((f, 21, 2), np.float32)
    pts[:, 0] = wrist
    for k, a0 in enumerate(_FINGER_ANGLES):
        a = angle + spread * a0
        for s in range(4):
            reach = size * (0.25 + 0.12 * s) * (1.0 - curl[k] * s / 4.0)
            pts[:, 1 + 4 * k + s] = wrist + reach * np.stack([np.sin(a), -np.cos(a)], -1)
    return pts


def synthetic_dataset(num_classes: int = 5, subjects: int = 4, clips_per_class: int = 4, frames: int = 40,
                      seed: int = 0, layout: BodyHandLayout = HRI_LAYOUT, image_size: tuple[int, int] = (640, 480),
                      classes: tuple[str, ...] | None = None, stride: int = 8) -> WindowDataset:
    """A constructed, learnable window dataset (see the module docstring)."""
    if layout.body.num_joints != 11:
        raise ValueError("synthetic_dataset builds the 11-joint HRI body only")
    rng = np.random.default_rng(seed)
    classes = classes or tuple(f"class_{k}" for k in range(num_classes))
    if len(classes) != num_classes:
        raise ValueError(f"synthetic_dataset: {len(classes)} names for {num_classes} classes")
    cls_dir = np.pi * np.arange(num_classes) / num_classes              # arm motion direction
    cls_freq = 1.0 + (np.arange(num_classes) % 2)                         # cycles per window-ish
    cls_hand_angle = np.linspace(-1.2, 1.2, num_classes)                  # hand orientation
    cls_curl = rng.uniform(0.0, 0.9, (num_classes, 5))                    # finger curl pattern
    out = {k: [] for k in ("body", "hands", "face", "label", "subject", "clip")}
    w, h = image_size
    for s in range(subjects):
        size = rng.uniform(45, 75)
        tempo = rng.uniform(0.8, 1.25)
        for k in range(num_classes):
            for c in range(clips_per_class):
                cx, cy = rng.uniform(0.3 * w, 0.7 * w), rng.uniform(0.45 * h, 0.6 * h)
                t = np.arange(frames) / 15.0 * tempo
                phase = rng.uniform(0, 2 * np.pi)
                body = np.repeat(_BODY11[None], frames, 0) + rng.normal(0, 0.02, (frames, 11, 2))
                swing = 0.5 * np.sin(2 * np.pi * cls_freq[k] * t + phase)
                d = np.array([np.cos(cls_dir[k]), np.sin(cls_dir[k])])
                body[:, 9] = [0.9, -0.9] + swing[:, None] * d          # left wrist (subject's left, image right)
                body[:, 7] = (body[:, 5] + body[:, 9]) / 2 + [0.15, 0.1]
                ang = cls_hand_angle[k] + 0.2 * swing
                left = _hand(body[:, 9], ang, 0.5, cls_curl[k], 0.6)
                right = _hand(body[:, 10], np.full(frames, np.pi), 0.4, np.full(5, 0.5), 0.6)
                hands = np.concatenate([left, right], 1) + rng.normal(0, 0.01, (frames, 42, 2))
                to_px = lambda p: p * size + [cx, cy]  # noqa: E731
                conf_b = rng.uniform(0.7, 1.0, (frames, 11, 1))
                conf_h = rng.uniform(0.5, 1.0, (frames, 42, 1))
                b = np.concatenate([to_px(body), conf_b], -1)
                hh = np.concatenate([to_px(hands), conf_h], -1)
                face = np.concatenate([rng.normal(0, 0.1, (frames, 2)), np.full((frames, 1), 0.9)], -1)
                wb, wh, wf = slice_windows(b, hh, face, 16, stride)
                out["body"].append(wb)
                out["hands"].append(wh)
                out["face"].append(wf)
                out["label"].append(np.full(len(wb), k))
                out["subject"].append(np.full(len(wb), f"s{s:02d}"))
                out["clip"].append(np.full(len(wb), f"s{s:02d}_{classes[k]}_{c}"))
    cat = {k: np.concatenate(v) for k, v in out.items()}
    cat["body"][..., 2] = np.clip(cat["body"][..., 2], 0, 1)
    return WindowDataset(cat["body"], cat["hands"], cat["face"], cat["label"], cat["subject"], cat["clip"], classes,
                         image_size, {"source": "sg.recognition.bench.synthetic_dataset", "seed": seed})


def _timeit(fn, repeats: int, warmup: int = 5) -> dict:
    """Median / p95 wall milliseconds of ``fn()``."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1000.0)
    a = np.asarray(times)
    return {"median_ms": float(np.median(a)), "p95_ms": float(np.percentile(a, 95)), "repeats": repeats}


def _inputs(n: int, layout: BodyHandLayout, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(n, 16, layout.body.num_joints, 9, generator=g),
            torch.randn(n, 16, layout.hands.num_joints, 9, generator=g), torch.rand(n, 16, 3, generator=g))


def bench_inference(repeats: int = 50, batches: tuple[int, ...] = (1, 3), with_compile: bool = True,
                    threads: int = 2) -> list[dict]:
    """Latency of the paper model per backend and batch size (model forward only; plus the full predict)."""
    from sg.recognition.model import DualStreamGCN, ModelConfig
    from sg.recognition.recognizer import Recognizer
    from sg.core.types import Window

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = DualStreamGCN(ModelConfig.paper(), 10).eval()
    layout = model.layout
    rows: list[dict] = []

    def add(backend: str, fn_for_batch) -> None:
        for n in batches:
            try:
                fn = fn_for_batch(n)
                rows.append({"backend": backend, "batch": n} | _timeit(fn, repeats))
            except Exception as exc:  # a backend that fails here is reported, not fatal
                rows.append({"backend": backend, "batch": n, "error": f"{type(exc).__name__}: {exc}"[:200]})

    def eager(n):
        x = _inputs(n, layout)
        return lambda: _infer(model, x)

    def eager_bf16(n):
        x = _inputs(n, layout)

        def run():
            with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
                model(*x)
        return run

    scripted = {}

    def torchscript(n):
        if "m" not in scripted:
            with torch.no_grad():
                scripted["m"] = torch.jit.freeze(torch.jit.trace(model, _inputs(3, layout), check_trace=False))
        x = _inputs(n, layout)
        return lambda: _infer(scripted["m"], x)

    add("eager fp32", eager)
    add("eager bf16 autocast", eager_bf16)
    add("torchscript (trace+freeze) fp32", torchscript)
    if with_compile:
        compiled = {}

        def comp(n):
            if "m" not in compiled:
                compiled["m"] = torch.compile(model, dynamic=False)
            x = _inputs(n, layout)
            return lambda: _infer(compiled["m"], x)
        add("torch.compile fp32", comp)
    try:
        import onnxruntime as ort

        from sg.recognition.recognizer import OnnxForward

        sess = OnnxForward(model, threads=threads).session

        def onnx(n):
            x = {k: v.numpy() for k, v in zip(("body", "hands", "face"), _inputs(n, layout))}
            return lambda: sess.run(None, x)
        add("onnxruntime fp32", onnx)
    except ImportError:
        rows.append({"backend": "onnxruntime fp32", "error": "onnxruntime not installed (pip install onnxruntime)"})
    rng = np.random.default_rng(0)

    def full(n, rec):
        ws = [Window(i, np.concatenate([rng.uniform(100, 500, (16, 11, 2)), rng.uniform(0, 1, (16, 11, 1))], -1),
                     np.concatenate([rng.uniform(100, 500, (16, 42, 2)), rng.uniform(0, 1, (16, 42, 1))], -1),
                     np.zeros((16, 3)), 0.0) for i in range(n)]
        return lambda: rec.predict(ws)
    classes = tuple(f"c{k}" for k in range(10))
    add("Recognizer.predict, backend torch (features + model + u)", lambda n: full(n, Recognizer(model, classes)))
    try:
        onnx_rec = Recognizer(model, classes, backend="onnx")
        add("Recognizer.predict, backend onnx (features + model + u)", lambda n: full(n, onnx_rec))
    except RuntimeError as exc:
        rows.append({"backend": "Recognizer.predict, backend onnx", "error": str(exc)})
    return rows


def _infer(model, x) -> None:
    with torch.inference_mode():
        model(*x)


TRAINING_LAYOUTS = ("ours", "pyskl")   # model.py's CPU layout; the same units as pyskl writes them (the naive reference)


def bench_training(steps: int = 6, batch_size: int = 64, precisions: tuple[str, ...] = ("fp32", "bf16"),
                   threads: int = 2, mode: str = "occlusion_aug", layouts: tuple[str, ...] = TRAINING_LAYOUTS,
                   rounds: int = 2) -> list[dict]:
    """Training throughput of the paper model on constructed windows, per precision and unit layout.

    Each step is ``sg.recognition.train.train_step`` (clean + corrupted views, one forward pass, SGD);
    the layouts compute the same function (``reference_layout``) and are timed in alternating rounds of
    ``steps / rounds`` steps, so a change in the machine's load falls on both.
    """
    from sg.recognition.model import DualStreamGCN
    from sg.recognition.reference_layout import reference_layout
    from sg.recognition.train import Prepared, TrainConfig, bf16_supported, train_step

    torch.set_num_threads(threads)
    ds = synthetic_dataset(num_classes=7, subjects=2, clips_per_class=4, frames=64, seed=0,
                           classes=tuple(f"c{k}" for k in range(7)))
    cfg = TrainConfig(mode=mode)
    data = Prepared(ds, cfg.features)
    per_round = max(1, steps // max(1, rounds))
    rows = []
    for prec in precisions:
        if prec == "bf16" and not bf16_supported():
            rows.append({"precision": prec, "error": "CPU has no AMX / AVX512-BF16"})
            continue
        torch.manual_seed(0)
        base = DualStreamGCN(cfg.model, len(ds.classes)).train()
        runs = {}
        for name in layouts:
            model = base if name == "ours" else reference_layout(base)
            opt = torch.optim.SGD(model.parameters(), lr=0.01, momentum=0.9, weight_decay=1e-4)
            runs[name] = {"model": model, "opt": opt, "gen": torch.Generator().manual_seed(0), "step": 0,
                          "wall": 0.0, "cpu": 0.0, "timed": 0}

        def step(run: dict) -> None:
            i = run["step"]
            idx = torch.arange(i * batch_size, (i + 1) * batch_size) % len(data)
            train_step(run["model"], run["opt"], data, idx, cfg, run["gen"], bf16=prec == "bf16")
            run["step"] += 1

        for run in runs.values():
            step(run)                                   # the first step allocates; not timed
        for _ in range(max(1, rounds)):
            for run in runs.values():
                t0, c0 = time.perf_counter(), time.process_time()
                for _ in range(per_round):
                    step(run)
                run["wall"] += time.perf_counter() - t0
                run["cpu"] += time.process_time() - c0
                run["timed"] += per_round
        for name, run in runs.items():
            w = run["timed"] * batch_size
            rows.append({"precision": prec, "layout": name, "mode": mode, "batch": batch_size, "steps": run["timed"],
                         "windows_per_s": w / run["wall"], "cpu_s_per_window": run["cpu"] / w,
                         "epoch_7k_s": 7055 / (w / run["wall"])})
    return rows


def machine() -> str:
    """This machine and the torch build it runs."""
    return f"{describe_machine()}, torch {torch.__version__}"


def build_parser() -> argparse.ArgumentParser:
    """The ``python -m sg.recognition.bench`` argument parser."""
    p = make_parser("python -m sg.recognition.bench", "Recognizer latency (per backend, 1 and 3 tracks) and training throughput "
                                            "(what the figures mean: docs/protocols.md, P2).")
    p.add_argument("--repeats", type=int, default=50, help="timed forward passes per latency row")
    p.add_argument("--threads", type=int, default=2,
                   help="CPU threads for torch and onnxruntime (0: automatic, 1 when other processes already fill "
                        "the cores, else all cores)")
    p.add_argument("--train-steps", type=int, default=6, help="timed training steps per precision")
    p.add_argument("--no-compile", action="store_true", help="skip torch.compile (its first call compiles for minutes)")
    p.add_argument("--skip-train", action="store_true", help="latency only")
    p.add_argument("--skip-latency", action="store_true", help="training throughput only")
    p.add_argument("--json", default=None, help="also write the figures to this JSON file; unset: print only")
    return p


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    from sg.core.cli import auto_threads

    args = build_parser().parse_args(argv)
    if args.threads < 0:
        print(f"error: --threads must be >= 0 (0: automatic), got {args.threads}", file=sys.stderr)
        return 2
    args.threads = args.threads or auto_threads()
    report: dict = {"machine": machine()}
    print(f"machine: {report['machine']}")
    if not args.skip_latency:
        report["inference"] = bench_inference(args.repeats, with_compile=not args.no_compile, threads=args.threads)
        print("\n| backend | batch | median ms | p95 ms |\n|---|---|---|---|")
        for r in report["inference"]:
            if "error" in r:
                print(f"| {r['backend']} | {r.get('batch', '')} | failed: {r['error']} | |")
            else:
                print(f"| {r['backend']} | {r['batch']} | {r['median_ms']:.2f} | {r['p95_ms']:.2f} |")
    if not args.skip_train:
        report["training"] = bench_training(args.train_steps, threads=args.threads)
        print("\n| precision | layout | mode | batch | windows/s (clean + corrupted views) | CPU s per window | "
              "7,055-window epoch, s |\n|---|---|---|---|---|---|---|")
        for r in report["training"]:
            if "error" in r:
                print(f"| {r['precision']} | failed: {r['error']} | | | | | |")
            else:
                print(f"| {r['precision']} | {r['layout']} | {r['mode']} | {r['batch']} | {r['windows_per_s']:.1f} | "
                      f"{r['cpu_s_per_window']:.4f} | {r['epoch_7k_s']:.0f} |")
    print(f"\nload average at the end: {os.getloadavg()[0]:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
