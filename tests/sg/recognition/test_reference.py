"""The channels-last model computes exactly what pyskl's NCHW convolutions compute."""

import copy

import pytest
import torch

from sg.core.skeleton import HRI_LAYOUT, NTU_LAYOUT
from sg.recognition.model import DualStreamGCN, ModelConfig
from sg.recognition.reference import ReferenceForward


def _inputs(layout, n: int, t: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(n, t, layout.body.num_joints, 9, generator=g, dtype=torch.float64),
            torch.randn(n, t, layout.hands.num_joints, 9, generator=g, dtype=torch.float64),
            torch.randn(n, t, 3, generator=g, dtype=torch.float64))


@pytest.mark.parametrize("config, layout, t", [
    (ModelConfig.small(), HRI_LAYOUT, 16),
    (ModelConfig.small(NTU_LAYOUT.name), NTU_LAYOUT, 13),      # odd length through the strided stage
    (ModelConfig.paper(), HRI_LAYOUT, 16),
])
def test_outputs_gradients_and_running_statistics_match_the_reference(config, layout, t):
    torch.manual_seed(0)
    fast = DualStreamGCN(config, 5).double().train()
    ref_model = copy.deepcopy(fast)
    inputs = _inputs(layout, 6, t)
    target = [torch.randn(6, 5, generator=torch.Generator().manual_seed(k), dtype=torch.float64) for k in range(3)]
    out_fast, out_ref = fast(*inputs), ReferenceForward(ref_model)(*inputs)
    for a, b in zip(out_fast, out_ref):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9)
    sum((o * w).sum() for o, w in zip(out_fast, target)).backward()
    sum((o * w).sum() for o, w in zip(out_ref, target)).backward()
    for (name, p), q in zip(fast.named_parameters(), ref_model.parameters()):
        torch.testing.assert_close(p.grad, q.grad, rtol=1e-7, atol=1e-9, msg=lambda m: f"{name}: {m}")
    for (name, a), b in zip(fast.state_dict().items(), ref_model.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9, msg=lambda m: f"{name}: {m}")  # BN statistics too


def test_eval_mode_matches_the_reference_in_float32():
    torch.manual_seed(1)
    model = DualStreamGCN(ModelConfig.paper(), 10).eval()
    inputs = tuple(x.float() for x in _inputs(HRI_LAYOUT, 3, 16, seed=2))
    with torch.no_grad():
        for a, b in zip(model(*inputs), ReferenceForward(model)(*inputs)):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
