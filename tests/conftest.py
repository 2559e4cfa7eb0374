import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def checkpoint(tmp_path_factory):
    """A randomly initialised small recognizer of the 10 classes (plumbing only; never committed)."""
    import torch

    from sg.checkpoint import save_checkpoint
    from sg.model import DualStreamGCN, ModelConfig
    from sg.types import ALL_CLASSES

    torch.manual_seed(0)
    config = ModelConfig.small()
    path = tmp_path_factory.mktemp("ckpt") / "small.safetensors"
    save_checkpoint(path, DualStreamGCN(config, len(ALL_CLASSES)),
                    {"classes": list(ALL_CLASSES), "layout": config.layout, "model_config": config.to_dict()})
    return str(path)
