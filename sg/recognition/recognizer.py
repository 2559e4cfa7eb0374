"""Online gesture recognizer (contract D): windows of tracked people in, predictions with u out.

All windows of a frame go through ONE batched forward pass; features come from
``sg.recognition.features.encode`` (the same function training uses) and u from ``sg.recognition.uncertainty``.

Backends: ``"torch"`` (eager, inference mode) or ``"onnx"`` (the same weights exported to ONNX
in memory at load time and run by ONNX Runtime; about 3x faster on a CPU, see ``sg.recognition.bench``).
``"auto"`` picks ONNX Runtime when it is installed.

Calibration: the checkpoint's ``temperature`` (``sg.recognition.calibration``; 1 when absent) divides the
fused logits and the two auxiliary heads' logits before the softmax, for either backend, so a
confidence threshold means what it says; argmax is unchanged.
"""

from __future__ import annotations

import io
import os
import warnings
from typing import Sequence

import numpy as np
import torch

from sg.core.skeleton import BodyHandLayout, get_layout
from sg.core.types import Prediction, Window
from sg.recognition.checkpoint import TEMPERATURE_RANGE, CheckpointError, load_model, temperature_of
from sg.recognition.features import FeatureConfig, encode
from sg.recognition.model import DualStreamGCN
from sg.recognition.uncertainty import UncertaintyWeights, uncertainty


class RecognizerInputError(ValueError):
    """A window handed to the recognizer is malformed; the message names the window and field."""


def window_arrays(windows: Sequence[Window], layout: BodyHandLayout, T: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate windows and stack them into (N,T,Jb,3), (N,T,42,3), (N,T,3) float32 arrays."""
    shapes = {"body": (T, layout.body.num_joints, 3), "hands": (T, layout.hands.num_joints, 3), "face": (T, 3)}
    out: dict[str, list[np.ndarray]] = {k: [] for k in shapes}
    for i, w in enumerate(windows):
        for name, shape in shapes.items():
            arr = np.asarray(getattr(w, name), dtype=np.float32)
            where = f"window {i} (track {w.track_id}) field {name!r}"
            if arr.shape != shape:
                raise RecognizerInputError(f"{where}: expected shape {shape}, got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise RecognizerInputError(f"{where}: contains NaN or infinite values")
            conf = arr[..., -1]
            if conf.min() < 0.0 or conf.max() > 1.0:
                raise RecognizerInputError(f"{where}: confidence outside [0, 1] (min {conf.min():.3g}, max {conf.max():.3g})")
            out[name].append(arr)
    return tuple(np.stack(out[k]) for k in ("body", "hands", "face"))  # type: ignore[return-value]


def export_onnx(model: DualStreamGCN, target: str | os.PathLike | io.BytesIO, T: int = 16) -> None:
    """Export the model (inputs body, hands, face; dynamic batch; T frames) to an ONNX file or buffer."""
    layout = model.layout
    args = (torch.zeros(1, T, layout.body.num_joints, 9), torch.zeros(1, T, layout.hands.num_joints, 9),
            torch.zeros(1, T, 3))
    names = ("body", "hands", "face", "fused", "body_logits", "hand_logits")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(model.eval(), args, target if isinstance(target, io.BytesIO) else str(target), dynamo=False,
                          opset_version=17, input_names=list(names[:3]), output_names=list(names[3:]),
                          dynamic_axes={k: {0: "n"} for k in names})


class OnnxForward:
    """ONNX Runtime session running an exported ``DualStreamGCN`` (logits as torch tensors)."""

    def __init__(self, model: DualStreamGCN, T: int = 16, threads: int = 0):
        try:
            import onnxruntime as ort
        except ImportError:
            raise RuntimeError("the 'onnx' recognizer backend needs onnxruntime: "
                               "pip install 'sociogesture-sim[onnx]' (or pip install onnxruntime onnx)") from None
        buf = io.BytesIO()
        export_onnx(model, buf, T)
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads or torch.get_num_threads()
        self.session = ort.InferenceSession(buf.getvalue(), options, providers=["CPUExecutionProvider"])

    def __call__(self, body: torch.Tensor, hands: torch.Tensor, face: torch.Tensor) -> tuple[torch.Tensor, ...]:
        feeds = {"body": body.numpy(), "hands": hands.numpy(), "face": face.numpy()}
        return tuple(torch.from_numpy(x) for x in self.session.run(None, feeds))


def resolve_backend(backend: str) -> str:
    """'auto' -> 'onnx' when onnxruntime is importable, else 'torch'; validates the name."""
    if backend not in ("auto", "torch", "onnx"):
        raise ValueError(f"recognizer backend must be auto, torch or onnx, got {backend!r}")
    if backend != "auto":
        return backend
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        return "torch"
    return "onnx"


class Recognizer:
    """The deployed dual-stream model behind a window -> Prediction interface."""

    def __init__(self, model: DualStreamGCN, classes: Sequence[str], *, window: int = 16, stride: int = 8,
                 version: str = "untracked", metadata: dict | None = None,
                 feature_config: FeatureConfig = FeatureConfig(),
                 weights: UncertaintyWeights = UncertaintyWeights(), backend: str = "torch",
                 temperature: float = 1.0):
        if len(classes) != model.num_classes:
            raise ValueError(f"Recognizer: {len(classes)} class names for a {model.num_classes}-class model")
        self.model = model.eval()
        self.classes: tuple[str, ...] = tuple(classes)
        self.layout: BodyHandLayout = get_layout(model.config.layout)
        self.window = int(window)
        self.stride = int(stride)
        self.version = version
        self.metadata = dict(metadata or {})
        self.feature_config = feature_config
        self.weights = weights
        t = temperature
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not np.isfinite(t) \
                or not TEMPERATURE_RANGE[0] <= t <= TEMPERATURE_RANGE[1]:
            raise ValueError(f"Recognizer: temperature must be a finite number in {list(TEMPERATURE_RANGE)}, got {t!r}")
        self.temperature = float(t)
        self.backend = resolve_backend(backend)
        self._forward = OnnxForward(self.model, self.window) if self.backend == "onnx" else self.model

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, expected_layout: str | None = None,
                        weights: UncertaintyWeights = UncertaintyWeights(), backend: str = "torch") -> "Recognizer":
        """Load a checkpoint written by ``sg.recognition.train`` (refuses corrupt files and other layouts)."""
        model, meta = load_model(path, expected_layout)
        try:
            features = FeatureConfig(**meta.get("feature_config", {}))
            window, stride = int(meta.get("window", 16)), int(meta.get("stride", 8))
        except (TypeError, ValueError) as exc:
            raise CheckpointError(f"{path}: field 'feature_config', 'window' or 'stride' is invalid ({exc})") from None
        return cls(model, meta["classes"], window=window, stride=stride, version=meta["weights_sha256"][:12],
                   metadata=meta, feature_config=features, weights=weights, backend=backend,
                   temperature=temperature_of(meta, path))

    def predict(self, windows: Sequence[Window]) -> list[Prediction]:
        """Classify all windows in one batched forward pass."""
        if len(windows) == 0:
            return []
        body, hands, face = window_arrays(windows, self.layout, self.window)
        probs = self.predict_arrays(body, hands, face)
        mean_conf = np.concatenate([body[..., 2].reshape(len(windows), -1), hands[..., 2].reshape(len(windows), -1)],
                                   axis=1).mean(axis=1)
        u, terms = uncertainty(*probs, mean_conf, self.weights)
        return [
            Prediction(track_id=w.track_id, classes=self.classes, fused=probs[0][i], body=probs[1][i],
                       hand=probs[2][i], u=float(u[i]), u_terms=tuple(float(x) for x in terms[i]), t=float(w.t_end))
            for i, w in enumerate(windows)
        ]

    def predict_arrays(self, body: np.ndarray, hands: np.ndarray, face: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Raw pixel arrays (N,T,Jb,3), (N,T,42,3), (N,T,3) -> fused, body, hand softmax (N, K) each
        (of the logits divided by ``self.temperature``)."""
        with torch.inference_mode():
            feats = encode(torch.from_numpy(np.ascontiguousarray(body, np.float32)),
                           torch.from_numpy(np.ascontiguousarray(hands, np.float32)),
                           torch.from_numpy(np.ascontiguousarray(face, np.float32)), self.layout, self.feature_config)
            logits = self._forward(*feats)
            t = self.temperature
            return tuple(torch.softmax(x.float() / t, dim=-1).numpy().astype(np.float32)  # type: ignore[return-value]
                         for x in logits)
