import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


import warnings  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402


def pytest_addoption(parser):
    parser.addoption("--stress", action="store_true", help="also run the stress tests (volume runs, minutes each)")


def pytest_collection_modifyitems(config, items):
    """Stress tests run only with --stress: CI runs their reduced versions, which are ordinary tests."""
    if config.getoption("--stress"):
        return
    skip = pytest.mark.skip(reason="a volume run: pass --stress to run it")
    for item in items:
        if "stress" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def checkpoint(tmp_path_factory):
    """A randomly initialised small recognizer of the 10 classes (plumbing only; never committed)."""
    from sg.recognition.checkpoint import save_checkpoint
    from sg.recognition.model import DualStreamGCN, ModelConfig
    from sg.core.types import ALL_CLASSES

    torch.manual_seed(0)
    config = ModelConfig.small()
    path = tmp_path_factory.mktemp("ckpt") / "small.safetensors"
    save_checkpoint(path, DualStreamGCN(config, len(ALL_CLASSES)),
                    {"classes": list(ALL_CLASSES), "layout": config.layout, "model_config": config.to_dict()})
    return str(path)


# --- tiny ONNX models exported from torch with the real YOLO11n / RTMW signatures --------------------
# (hardware tests and contracts). Their outputs are known functions of the input (fixed boxes and
# SimCC peaks, scores read from chosen pixels), so preprocessing and decoding can be checked against
# exact positions.

ANCHORS = 8400
IN_W, IN_H, K = 192, 256, 133
RNG = np.random.default_rng(3)
BINS_X = RNG.integers(0, IN_W * 2, K)
BINS_Y = RNG.integers(0, IN_H * 2, K)
BINS_X[:3], BINS_Y[:3] = (0, IN_W, 2 * IN_W - 2), (0, IN_H, 2 * IN_H - 2)  # corner, centre, far corner


class FakeYolo(torch.nn.Module):
    """Fixed boxes; anchor scores read from input pixels, so normalisation and colour order are observable.

    anchor 0: person box (cx 320, cy 320, w 100, h 200), score = R channel at input (320, 320)
    anchor 1: overlapping person box, score = 0.5 * R at (320, 320)  -> must be removed by NMS
    anchor 2: person box in the corner, score = input G at (5, 5), which lies in the letterbox pad
    anchor 3: a class-1 (bicycle) box with score 1                   -> not a person
    """

    def __init__(self):
        super().__init__()
        base = torch.zeros(1, 84, ANCHORS)
        base[0, :4, 0] = torch.tensor([320.0, 320.0, 100.0, 200.0])
        base[0, :4, 1] = torch.tensor([325.0, 320.0, 100.0, 200.0])
        base[0, :4, 2] = torch.tensor([40.0, 100.0, 40.0, 40.0])
        base[0, :4, 3] = torch.tensor([500.0, 300.0, 50.0, 50.0])
        base[0, 5, 3] = 1.0
        self.register_buffer("base", base)
        masks = torch.zeros(3, 1, 84, ANCHORS)
        masks[0, 0, 4, 0] = 1.0
        masks[1, 0, 4, 1] = 0.5
        masks[2, 0, 4, 2] = 1.0
        self.register_buffer("masks", masks)

    def forward(self, images):
        red = images[:, 0, 320, 320].reshape(-1, 1, 1)
        pad = images[:, 1, 5, 5].reshape(-1, 1, 1)
        return self.base + self.masks[0] * red + self.masks[1] * red + self.masks[2] * pad


class FakeRtmw(torch.nn.Module):
    """SimCC outputs one-hot at fixed bins; the peak height is 0.5 + 0.1 * (normalised R at the crop centre)."""

    def __init__(self):
        super().__init__()
        sx = torch.zeros(1, K, IN_W * 2)
        sy = torch.zeros(1, K, IN_H * 2)
        sx[0, torch.arange(K), torch.as_tensor(BINS_X)] = 1.0
        sy[0, torch.arange(K), torch.as_tensor(BINS_Y)] = 1.0
        self.register_buffer("sx", sx)
        self.register_buffer("sy", sy)

    def forward(self, x):
        v = (0.5 + 0.1 * x[:, 0, IN_H // 2, IN_W // 2]).reshape(-1, 1, 1)
        return self.sx * v, self.sy * v


@pytest.fixture(scope="session")
def yolo_path(tmp_path_factory):
    """A fake yolo11n.onnx: input (1, 3, 640, 640), output (1, 84, 8400)."""
    pytest.importorskip("onnx")
    path = tmp_path_factory.mktemp("yolo") / "yolo11n.onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(FakeYolo(), torch.zeros(1, 3, 640, 640), str(path), dynamo=False, input_names=["images"], output_names=["output0"])
    return path


@pytest.fixture(scope="session")
def rtmw_path(tmp_path_factory):
    """A fake RTMW .onnx: input (N, 3, 256, 192), outputs simcc_x (N, 133, 384), simcc_y (N, 133, 512)."""
    pytest.importorskip("onnx")
    path = tmp_path_factory.mktemp("rtmw") / "rtmw.onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(FakeRtmw(), torch.zeros(2, 3, IN_H, IN_W), str(path), dynamo=False, input_names=["input"],
                          output_names=["simcc_x", "simcc_y"], dynamic_axes={"input": {0: "n"}, "simcc_x": {0: "n"}, "simcc_y": {0: "n"}})
    return path


@pytest.fixture(scope="session")
def rtmw_bins():
    """(bins_x, bins_y): the SimCC bin at which the fake RTMW peaks, per keypoint (input 192 x 256)."""
    return BINS_X.copy(), BINS_Y.copy()


# --- a deploy session that walks the robot: shared by the signal and DDS-fault tests -----------------------
DEPLOY_VIDEO_FRAMES = 600   # 20 s of video; the replay runs faster than that, but the run is signalled within seconds
DEPLOY_SITECUSTOMIZE = """
# the PyPI wheel unitree-sdk2 1.0.1 imports a 'b2' package it does not ship
import signal, sys, types
sys.modules.setdefault("unitree_sdk2py.b2", types.ModuleType("unitree_sdk2py.b2"))
# a test runner started in the background ignores SIGINT, and so would its children: act as a terminal would
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
"""


@pytest.fixture(scope="session")
def walking_deploy_inputs(tmp_path_factory, yolo_path, rtmw_path):
    """A red session video (the fake detector sees one person at about 5 m), a recognizer that always reads
    "come" (so the default policy approaches at the first window), and a sitecustomize folder for PYTHONPATH."""
    import cv2

    from sg.core.types import ALL_CLASSES
    from sg.recognition.checkpoint import save_checkpoint
    from sg.recognition.model import DualStreamGCN, ModelConfig

    root = tmp_path_factory.mktemp("walking_deploy")
    video = root / "session.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
    for i in range(DEPLOY_VIDEO_FRAMES):
        bgr = np.zeros((480, 640, 3), np.uint8)
        bgr[..., 2] = 255
        bgr[10:20, 10 + i % 40:20 + i % 40] = 0
        writer.write(bgr)
    writer.release()
    torch.manual_seed(0)
    config = ModelConfig.small()
    model = DualStreamGCN(config, len(ALL_CLASSES))
    with torch.no_grad():
        for head in (model.fused_head, model.body_head, model.hand_head):
            head.bias[ALL_CLASSES.index("come")] += 20.0
    ckpt = root / "come.safetensors"
    save_checkpoint(ckpt, model, {"classes": list(ALL_CLASSES), "layout": config.layout, "model_config": config.to_dict()})
    site = root / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(DEPLOY_SITECUSTOMIZE)
    return {"video": video, "yolo": yolo_path, "rtmw": rtmw_path, "checkpoint": ckpt, "site": site}

