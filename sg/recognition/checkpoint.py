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
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{path}: field {_META_KEY!r} is not valid JSON ({exc})") from None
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
    return state, meta


def load_model(path: str | os.PathLike, expected_layout: str | None = None):
    """Build the ``DualStreamGCN`` a checkpoint describes and load its weights: (model, metadata)."""
    from sg.recognition.model import DualStreamGCN, ModelConfig, ModelConfigError

    state, meta = load_checkpoint(path, expected_layout)
    try:
        config = ModelConfig.from_dict(meta["model_config"])
    except (ModelConfigError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: field 'model_config' is invalid ({exc})") from None
    if config.layout != meta["layout"]:
        raise CheckpointError(f"{path}: field 'layout' {meta['layout']!r} disagrees with model_config.layout {config.layout!r}")
    classes = meta["classes"]
    if not isinstance(classes, list) or len(classes) < 2 or not all(isinstance(c, str) for c in classes):
        raise CheckpointError(f"{path}: field 'classes' must be a list of at least 2 names, got {classes!r}")
    model = DualStreamGCN(config, len(classes))
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0] if str(exc) else "mismatch"
        raise CheckpointError(f"{path}: weights do not fit the model described by 'model_config' ({first})") from None
    model.eval()
    return model, meta
