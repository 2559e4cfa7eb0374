"""Checkpoints: round trip, refusal of tampered / truncated / foreign-layout / non-sg files."""


import pytest
import torch

from sg.recognition.checkpoint import CheckpointError, load_checkpoint, load_model, read_metadata, save_checkpoint
from sg.recognition.model import DualStreamGCN, ModelConfig



def _save(path, layout="hri53"):
    torch.manual_seed(0)
    model = DualStreamGCN(ModelConfig.small(layout), 3)
    meta = {"classes": ["come", "wave", "stop"], "layout": layout, "model_config": model.config.to_dict()}
    save_checkpoint(path, model, meta)
    return model


def test_round_trip(tmp_path):
    path = tmp_path / "m.safetensors"
    model = _save(path)
    state, meta = load_checkpoint(path, expected_layout="hri53")
    assert meta["classes"] == ["come", "wave", "stop"] and len(meta["weights_sha256"]) == 64
    for k, v in model.state_dict().items():
        assert torch.equal(state[k], v)
    loaded, _ = load_model(path)
    x = (torch.randn(1, 16, 11, 9), torch.randn(1, 16, 42, 9), torch.rand(1, 16, 3))
    with torch.no_grad():
        assert torch.allclose(loaded(*x)[0], model.eval()(*x)[0])
    assert [p.name for p in tmp_path.iterdir()] == ["m.safetensors"]


def test_tampered_weights_are_refused(tmp_path):
    path = tmp_path / "m.safetensors"
    _save(path)
    data = bytearray(path.read_bytes())
    data[-100] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="weights_sha256"):
        load_checkpoint(path)


def test_truncated_file_is_refused(tmp_path):
    path = tmp_path / "m.safetensors"
    _save(path)
    path.write_bytes(path.read_bytes()[:-500])
    with pytest.raises(CheckpointError, match="m.safetensors"):
        load_checkpoint(path)


def test_other_layout_and_foreign_files_are_refused(tmp_path):
    path = tmp_path / "ntu.safetensors"
    _save(path, layout="ntu59")
    with pytest.raises(CheckpointError, match="layout"):
        load_checkpoint(path, expected_layout="hri53")
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x00" * 64)
    with pytest.raises(CheckpointError, match="junk"):
        read_metadata(junk)
    from safetensors.torch import save_file
    plain = tmp_path / "plain.safetensors"
    save_file({"w": torch.zeros(2)}, str(plain))
    with pytest.raises(CheckpointError, match="sg_metadata"):
        load_checkpoint(plain)


def test_metadata_mismatching_weights_is_refused(tmp_path):
    path = tmp_path / "m.safetensors"
    model = DualStreamGCN(ModelConfig.small(), 3)
    cfg = ModelConfig.small().to_dict() | {"base_channels": 18}
    save_checkpoint(path, model, {"classes": ["a", "b", "c"], "layout": "hri53", "model_config": cfg})
    with pytest.raises(CheckpointError, match="model_config"):
        load_model(path)
    with pytest.raises(CheckpointError, match="JSON"):
        save_checkpoint(tmp_path / "x.safetensors", model, {"bad": object()})


@pytest.mark.parametrize("bad", ["1.5", None, True, float("nan"), float("inf"), 0.0, -2.0, 1e6, [1.0]])
def test_invalid_temperature_is_refused_naming_file_and_field(tmp_path, bad):
    from sg.recognition.recognizer import Recognizer

    torch.manual_seed(0)
    model = DualStreamGCN(ModelConfig.small(), 3)
    path = tmp_path / "t.safetensors"
    save_checkpoint(path, model, {"classes": ["come", "wave", "stop"], "layout": "hri53",
                                  "model_config": model.config.to_dict(), "temperature": bad})
    for load in (load_checkpoint, load_model, Recognizer.from_checkpoint):
        with pytest.raises(CheckpointError, match=r"t\.safetensors.*'temperature'"):
            load(path)


def test_temperature_defaults_to_one_and_valid_values_load(tmp_path):
    from sg.recognition.checkpoint import temperature_of

    path = tmp_path / "m.safetensors"
    _save(path)
    assert temperature_of(read_metadata(path), path) == 1.0
    assert temperature_of({"temperature": 2}, path) == 2.0
    assert temperature_of({"temperature": 0.5}, path) == 0.5
