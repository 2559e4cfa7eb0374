"""Safe checkpoints: safetensors weights with JSON metadata in the file header; never unpickled.

The metadata carries at least the class names, the layout name, the model config and a
sha256 of the weights; ``load_checkpoint`` recomputes that hash and refuses a file whose
weights do not match (tampered or truncated), or one trained for another layout. An optional
``temperature`` (the fused-logit temperature of ``sg.recognition.calibration``) must be a finite number in
[0.01, 100]; a checkpoint without it means T = 1.
"""

from __future__ import annotations

import hashlib
import json
import math
import os

import torch
from torch import nn

from sg.core.io import atomic_output

FORMAT = "sg-checkpoint/1"
_META_KEY = "sg_metadata"


class CheckpointError(ValueError):
    """A checkpoint cannot be used; the message names the file and the field."""


TEMPERATURE_RANGE = (1e-2, 1e2)


def temperature_of(meta: dict, path: str | os.PathLike = "<checkpoint>") -> float:
    """The calibration temperature a checkpoint's metadata declares (1.0 when absent); refuses a
    non-numeric, non-finite or out-of-range value with a ``CheckpointError`` naming file and field."""
    if "temperature" not in meta:
        return 1.0
    t = meta["temperature"]
    if isinstance(t, bool) or not isinstance(t, (int, float)):
        raise CheckpointError(f"{path}: field 'temperature' must be a number, got {t!r}")
    lo, hi = TEMPERATURE_RANGE
    if not math.isfinite(t) or not lo <= t <= hi:
        raise CheckpointError(f"{path}: field 'temperature' must be a finite number in [{lo:g}, {hi:g}], got {t!r}")
    return float(t)


def weights_sha256(state_dict: dict[str, torch.Tensor]) -> str:
    """Hash of names, dtypes, shapes and bytes of every tensor, in sorted name order."""
    h = hashlib.sha256()
    for name in sorted(state_dict):
        t = state_dict[name].detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def save_checkpoint(path: str | os.PathLike, model: nn.Module | dict[str, torch.Tensor], metadata: dict) -> str:
    """Write weights + metadata atomically; returns the weights' sha256 (stored as ``weights_sha256``)."""
    from safetensors.torch import save_file

    state = model.state_dict() if isinstance(model, nn.Module) else model
    state = {k: v.detach().cpu().contiguous().clone() for k, v in state.items()}
    digest = weights_sha256(state)
    meta = dict(metadata)
    meta["format"] = FORMAT
    meta["weights_sha256"] = digest
    try:
        header = json.dumps(meta)
    except TypeError as exc:
        raise CheckpointError(f"{path}: metadata is not JSON-serialisable ({exc})") from None
    with atomic_output(path) as tmp:
        save_file(state, str(tmp), metadata={_META_KEY: header})
    return digest


def read_metadata(path: str | os.PathLike) -> dict:
    """The JSON metadata of a checkpoint, without loading (or verifying) the weights."""
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt") as f:
            raw = (f.metadata() or {}).get(_META_KEY)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: file not found") from None
    except Exception as exc:  # safetensors raises its own error types for corrupt headers
        raise CheckpointError(f"{path}: not a readable safetensors checkpoint ({exc})") from None
    if raw is None:
        raise CheckpointError(f"{path}: field {_META_KEY!r} missing from the header (not an sg checkpoint)")
    try:
        meta = json.loads(raw)
    except (ValueError, RecursionError) as exc:  # bad JSON, integers of over 4300 digits, absurd nesting
        reason = exc if isinstance(exc, ValueError) else "nested too deeply"
        raise CheckpointError(f"{path}: field {_META_KEY!r} is not valid JSON ({reason})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: field 'format' must be {FORMAT!r}, got {meta.get('format') if isinstance(meta, dict) else meta!r}")
    return meta


def load_checkpoint(path: str | os.PathLike, expected_layout: str | None = None
                    ) -> tuple[dict[str, torch.Tensor], dict]:
    """Load (state_dict, metadata), verifying the weights hash and, if given, the layout."""
    from safetensors.torch import load_file

    meta = read_metadata(path)
    for key in ("classes", "layout", "model_config", "weights_sha256"):
        if key not in meta:
            raise CheckpointError(f"{path}: metadata field {key!r} missing")
    if not isinstance(meta["weights_sha256"], str):
        raise CheckpointError(f"{path}: field 'weights_sha256' must be a hex string, got {meta['weights_sha256']!r}")
    if expected_layout is not None and meta["layout"] != expected_layout:
        raise CheckpointError(f"{path}: field 'layout' is {meta['layout']!r}, but this system uses {expected_layout!r}")
    temperature_of(meta, path)
    try:
        state = load_file(str(path))
    except Exception as exc:
        raise CheckpointError(f"{path}: weights cannot be read ({exc})") from None
    digest = weights_sha256(state)
    if digest != meta["weights_sha256"]:
        raise CheckpointError(f"{path}: field 'weights_sha256' does not match the weights "
                              f"(stored {meta['weights_sha256'][:12]}, computed {digest[:12]}): file tampered or corrupt")
    for name, tensor in state.items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise CheckpointError(f"{path}: tensor {name!r} holds NaN or infinite weights")
    return state, meta


def _check_config_scale(path: str | os.PathLike, cfg: dict, state: dict[str, torch.Tensor]) -> None:
    """Refuse a ``model_config`` whose numbers no model of these weights can have, before building one.

    A model has no more stages or list entries than tensors, and no number in its config above its
    weight count; a forged config (a width of 10**9, a million stages) would otherwise make the loader
    build, and allocate, a model of any size before its shapes could be compared with the file's.
    """
    n_tensors, n_weights = len(state), sum(t.numel() for t in state.values())
    for key, value in cfg.items():
        values = value if isinstance(value, list) else [value]
        if len(values) > n_tensors:
            raise CheckpointError(f"{path}: field 'model_config.{key}' has {len(values)} entries, more than the "
                                  f"{n_tensors} tensors in the file")
        for v in values:
            if isinstance(v, (int, float)) and not isinstance(v, bool) and not abs(v) <= n_weights:
                raise CheckpointError(f"{path}: field 'model_config.{key}' is {v!r}: out of range for a model of "
                                      f"{n_weights} weights")
    stages = cfg.get("num_stages")
    if isinstance(stages, int) and stages > n_tensors:
        raise CheckpointError(f"{path}: field 'model_config.num_stages' is {stages}, more than the {n_tensors} "
                              "tensors in the file")


def load_model(path: str | os.PathLike, expected_layout: str | None = None):
    """Build the ``DualStreamGCN`` a checkpoint describes and load its weights: (model, metadata)."""
    from sg.recognition.model import DualStreamGCN, ModelConfig, ModelConfigError

    state, meta = load_checkpoint(path, expected_layout)
    classes = meta["classes"]
    if (not isinstance(classes, list) or len(classes) < 2 or not all(isinstance(c, str) for c in classes)
            or len(set(classes)) != len(classes)):
        raise CheckpointError(f"{path}: field 'classes' must be a list of at least 2 distinct names, got {classes!r}")
    if not isinstance(meta["model_config"], dict):
        raise CheckpointError(f"{path}: field 'model_config' must be an object, got {meta['model_config']!r}")
    _check_config_scale(path, meta["model_config"], state)
    try:
        config = ModelConfig.from_dict(meta["model_config"])
        # Every stage mixes its channels densely, so a model needs at least this many weights (a
        # valid config has 3.7x more or above): a larger bound cannot describe the file's weights.
        widths = config.stage_channels()
        least = (2 * sum(c * c for c in widths) + config.d_model ** 2 + len(classes) * config.d_model
                 + config.in_channels * (widths[0] if widths else 0))
        too_big = least > sum(t.numel() for t in state.values())
    except (ModelConfigError, TypeError, ValueError, ArithmeticError) as exc:
        raise CheckpointError(f"{path}: field 'model_config' is invalid ({exc})") from None
    if too_big:
        raise CheckpointError(f"{path}: field 'model_config' describes a model of at least {least} weights, "
                              "more than the file holds")
    if config.layout != meta["layout"]:
        raise CheckpointError(f"{path}: field 'layout' {meta['layout']!r} disagrees with model_config.layout {config.layout!r}")
    try:
        model = DualStreamGCN(config, len(classes))
    except Exception as exc:  # any failure to build the model described is a bad config
        raise CheckpointError(f"{path}: field 'model_config' describes no buildable model ({exc})") from None
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
        first = lines[1] if len(lines) > 1 else (lines[0] if lines else "mismatch")
        raise CheckpointError(f"{path}: weights do not fit the model described by 'model_config' and 'classes' "
                              f"({first})") from None
    model.eval()
    return model, meta
