"""Recognizer (contract D): one batched pass, batch-consistent outputs, clear input errors."""

import numpy as np
import pytest
import torch

from sg.core.types import ORIGINAL_CLASSES, Window
from sg.recognition.checkpoint import save_checkpoint
from sg.recognition.model import DualStreamGCN, ModelConfig
from sg.recognition.recognizer import Recognizer, RecognizerInputError



@pytest.fixture()
def recognizer(tmp_path):
    torch.manual_seed(0)
    model = DualStreamGCN(ModelConfig.small(), 7)
    for h in model.heads():
        torch.nn.init.normal_(h.weight)
    path = tmp_path / "m.safetensors"
    save_checkpoint(path, model, {"classes": list(ORIGINAL_CLASSES), "layout": "hri53",
                                  "model_config": model.config.to_dict(), "window": 16, "stride": 8})
    return Recognizer.from_checkpoint(path, expected_layout="hri53")


def _window(track, seed):
    rng = np.random.default_rng(seed)
    body = np.concatenate([rng.uniform(100, 500, (16, 11, 2)), rng.uniform(0.3, 1, (16, 11, 1))], -1)
    hands = np.concatenate([rng.uniform(100, 500, (16, 42, 2)), rng.uniform(0.3, 1, (16, 42, 1))], -1)
    face = np.concatenate([rng.uniform(-1, 1, (16, 2)), np.ones((16, 1))], -1)
    return Window(track, body.astype(np.float32), hands.astype(np.float32), face.astype(np.float32), t_end=2.5 + track)


def test_contract_attributes(recognizer):
    assert recognizer.classes == ORIGINAL_CLASSES and recognizer.layout.name == "hri53"
    assert recognizer.window == 16 and recognizer.stride == 8 and len(recognizer.version) == 12


def test_one_forward_pass_for_all_windows(recognizer):
    calls = []
    handle = recognizer.model.register_forward_hook(lambda m, i, o: calls.append(i[0].shape[0]))
    preds = recognizer.predict([_window(i, i) for i in range(3)])
    handle.remove()
    assert calls == [3]
    assert [p.track_id for p in preds] == [0, 1, 2] and preds[2].t == 4.5
    for p in preds:
        for probs in (p.fused, p.body, p.hand):
            assert probs.shape == (7,) and abs(probs.sum() - 1) < 1e-5
        assert 0 <= p.u <= 1 and len(p.u_terms) == 3 and p.label in ORIGINAL_CLASSES


def test_batched_equals_single(recognizer):
    ws = [_window(i, 10 + i) for i in range(3)]
    batched = recognizer.predict(ws)
    single = [recognizer.predict([w])[0] for w in ws]
    for a, b in zip(batched, single):
        assert np.allclose(a.fused, b.fused, atol=1e-5) and abs(a.u - b.u) < 1e-5
    assert recognizer.predict([]) == []


@pytest.mark.parametrize("field,bad,needle", [
    ("body", lambda a: a[:, :10], "shape"),
    ("hands", lambda a: np.where(np.arange(3) == 0, np.nan, a), "NaN"),
    ("hands", lambda a: a * np.array([1, 1, 2.0]), "confidence"),
    ("face", lambda a: a[:8], "shape"),
])
def test_bad_windows_are_named(recognizer, field, bad, needle):
    w = _window(5, 0)
    broken = Window(**{**w.__dict__, field: bad(getattr(w, field))})
    with pytest.raises(RecognizerInputError) as err:
        recognizer.predict([_window(1, 1), broken])
    assert "window 1" in str(err.value) and field in str(err.value) and needle in str(err.value)


def test_onnx_backend_matches_torch(recognizer):
    pytest.importorskip("onnxruntime")
    fast = Recognizer(recognizer.model, recognizer.classes, backend="onnx")
    assert fast.backend == "onnx"
    ws = [_window(i, 20 + i) for i in range(3)]
    for a, b in zip(recognizer.predict(ws), fast.predict(ws)):
        assert np.allclose(a.fused, b.fused, atol=1e-4) and np.allclose(a.hand, b.hand, atol=1e-4)
        assert abs(a.u - b.u) < 1e-4
    with pytest.raises(ValueError, match="backend"):
        Recognizer(recognizer.model, recognizer.classes, backend="tensorrt")


def _with_temperature(tmp_path, recognizer, t, name="t.safetensors"):
    meta = {k: v for k, v in recognizer.metadata.items() if k not in ("format", "weights_sha256")}
    path = tmp_path / name
    save_checkpoint(path, recognizer.model, dict(meta, temperature=t))
    return path


@pytest.mark.parametrize("backend", ["torch", "onnx"])
def test_checkpoint_temperature_softens_probabilities_and_keeps_argmax(recognizer, tmp_path, backend):
    if backend == "onnx":
        pytest.importorskip("onnxruntime")
    assert recognizer.temperature == 1.0     # no 'temperature' in the metadata: T = 1
    windows = [_window(i, i) for i in range(4)]
    base = recognizer.predict(windows)
    hot = Recognizer.from_checkpoint(_with_temperature(tmp_path, recognizer, 4.0), backend=backend)
    assert hot.temperature == 4.0 and hot.backend == backend
    soft = hot.predict(windows)
    for a, b in zip(base, soft):
        for pa, pb in ((a.fused, b.fused), (a.body, b.body), (a.hand, b.hand)):   # all three heads
            assert int(pa.argmax()) == int(pb.argmax())
            assert pb.max() < pa.max()
            # exactly softmax(log p / T): the logits divided by T
            expected = np.exp(np.log(pa.astype(np.float64)) / 4.0)
            np.testing.assert_allclose(pb, expected / expected.sum(), rtol=2e-3, atol=1e-5)
        assert b.label == a.label


def test_recognizer_refuses_a_bad_temperature_argument(recognizer):
    for bad in (0.0, -1.0, float("nan"), "2"):
        with pytest.raises(ValueError, match="temperature"):
            Recognizer(recognizer.model, recognizer.classes, temperature=bad)
