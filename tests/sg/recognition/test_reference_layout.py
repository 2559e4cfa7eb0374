"""pyskl's layout of the recognizer's units (the bench's naive reference) computes the model's own function."""

import torch
from torch import nn

from sg.recognition.model import DualStreamGCN, ModelConfig
from sg.recognition.reference_layout import ReferenceGraphConv, ReferenceMultiScaleTCN, reference_layout


def _model(config: ModelConfig) -> DualStreamGCN:
    torch.manual_seed(0)
    model = DualStreamGCN(config, 6).double()
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():        # BatchNorm away from its identity start, so a mis-sliced channel shows
        for m in model.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.copy_(torch.rand(m.num_features, generator=g, dtype=torch.float64) - 0.5)
                m.running_var.copy_(0.5 + torch.rand(m.num_features, generator=g, dtype=torch.float64))
                m.weight.copy_(0.5 + torch.rand(m.num_features, generator=g, dtype=torch.float64))
                m.bias.copy_(0.2 * torch.rand(m.num_features, generator=g, dtype=torch.float64) - 0.1)
        for head in model.heads():   # heads start near zero; larger ones make the comparison sharper
            head.weight.normal_(0, 1.0, generator=g)
    return model


def _inputs(n: int = 3) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(2)
    return (torch.randn(n, 16, 11, 9, generator=g, dtype=torch.float64),
            torch.randn(n, 16, 42, 9, generator=g, dtype=torch.float64),
            torch.rand(n, 16, 3, generator=g, dtype=torch.float64))


def test_every_unit_is_replaced_and_the_parameter_count_is_kept():
    model = _model(ModelConfig.small())
    ref = reference_layout(model)
    blocks = list(ref.body_backbone.blocks) + list(ref.hand_backbone.blocks)
    assert blocks and all(isinstance(b.gcn, ReferenceGraphConv) and isinstance(b.tcn, ReferenceMultiScaleTCN)
                          for b in blocks)
    assert sum(p.numel() for p in ref.parameters()) == sum(p.numel() for p in model.parameters())
    assert all(p.dtype == torch.float64 for p in ref.parameters())


def test_the_paper_model_in_pyskls_layout_gives_the_same_logits_in_eval_and_train_mode():
    model = _model(ModelConfig.paper())
    ref = reference_layout(model)
    x = _inputs()
    for train in (False, True):
        model.train(train)
        ref.train(train)
        with torch.no_grad():
            for a, b in zip(model(*x), ref(*x)):
                assert a.abs().max() > 0.1
                torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10)


def test_the_same_loss_gives_the_same_gradient_on_the_first_graph_unit():
    model = _model(ModelConfig.small()).train()
    ref = reference_layout(model).train()
    x = _inputs()
    for m in (model, ref):
        m(*x)[0].logsumexp(-1).sum().backward()
    ours, theirs = model.body_backbone.blocks[0].gcn, ref.body_backbone.blocks[0].gcn
    torch.testing.assert_close(ours.A.grad, theirs.A.grad, rtol=1e-9, atol=1e-10)
    cout, cin, _, k = ours.conv.weight.shape
    torch.testing.assert_close(ours.conv.weight.grad.permute(0, 3, 1, 2).reshape(cout, k * cin, 1, 1),
                               theirs.conv.weight.grad, rtol=1e-9, atol=1e-10)


def test_the_copy_leaves_the_original_model_untouched():
    model = _model(ModelConfig.small())
    before = {k: v.clone() for k, v in model.state_dict().items()}
    ref = reference_layout(model).train()
    opt = torch.optim.SGD(ref.parameters(), lr=0.1)
    ref(*_inputs())[0].sum().backward()
    opt.step()
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
