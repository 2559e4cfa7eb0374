"""Dual-stream model: shapes, the paper parameter count, heads, backbone parameters, summary."""

import pytest
import torch
from torch import nn

from sg.core.skeleton import HRI_LAYOUT, NTU_LAYOUT
from sg.recognition.model import DualStreamGCN, ModelConfig, ModelConfigError, adjacency, count_flops, count_parameters, summary



def test_paper_config_has_about_1_3m_parameters_and_right_shapes():
    torch.manual_seed(0)
    model = DualStreamGCN(ModelConfig.paper(), 10).eval()
    assert abs(count_parameters(model) - 1.3e6) / 1.3e6 < 0.10
    x = (torch.randn(2, 16, 11, 9), torch.randn(2, 16, 42, 9), torch.rand(2, 16, 3))
    with torch.no_grad():
        fused, body, hand = model(*x)
    assert fused.shape == body.shape == hand.shape == (2, 10)


def test_heads_are_plain_linear_and_backbone_excludes_them():
    model = DualStreamGCN(ModelConfig.small(), 7)
    assert all(isinstance(h, nn.Linear) for h in (model.fused_head, model.body_head, model.hand_head))
    assert model.fused_head.in_features == 2 * model.config.d_model and model.fused_head.out_features == 7
    backbone = {id(p) for p in model.backbone_parameters()}
    heads = {id(p) for h in model.heads() for p in h.parameters()}
    assert not backbone & heads and backbone | heads == {id(p) for p in model.parameters()}


def test_ntu_layout_and_longer_windows():
    model = DualStreamGCN(ModelConfig.small(NTU_LAYOUT.name), 5).eval()
    with torch.no_grad():
        out = model(torch.randn(1, 40, 17, 9), torch.randn(1, 40, 42, 9), torch.rand(1, 40, 3))
    assert out[0].shape == (1, 5)


def test_face_feature_changes_the_output():
    torch.manual_seed(0)
    model = DualStreamGCN(ModelConfig.small(), 4).eval()
    b, h = torch.randn(1, 16, 11, 9), torch.randn(1, 16, 42, 9)
    with torch.no_grad():
        for head in model.heads():
            nn.init.normal_(head.weight)
        a = model(b, h, torch.zeros(1, 16, 3))[0]
        c = model(b, h, torch.ones(1, 16, 3))[0]
    assert not torch.allclose(a, c)


def test_config_round_trip_and_validation():
    cfg = ModelConfig.paper()
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ModelConfigError, match="bogus"):
        ModelConfig.from_dict(cfg.to_dict() | {"bogus": 1})
    with pytest.raises(ModelConfigError, match="heads"):
        ModelConfig(d_model=30, heads=4)
    with pytest.raises(ValueError, match="layout"):
        ModelConfig(layout="nope")


def test_adjacency_is_pyskl_spatial():
    A = adjacency(HRI_LAYOUT.body)
    assert A.shape == (3, 11, 11)
    assert A[1, 5, 7] == 1.0                    # elbow (child) pools from shoulder (parent)
    assert A[2, 7, 5] == 1.0                    # shoulder pools from its single child
    assert A[2, 1, 0] == pytest.approx(1 / 4)   # nose has 4 children: eyes and shoulders
    assert (A[0] == torch.eye(11).numpy()).all()


def test_flop_count_scales_with_persons_and_frames():
    model = DualStreamGCN(ModelConfig.small(), 5)
    one, two = count_flops(model, 16, 1), count_flops(model, 16, 2)
    assert one["total"] > one["hand_backbone"] > one["body_backbone"] > 0
    assert two["total"] == pytest.approx(2 * one["total"], rel=1e-6)
    assert count_flops(model, 32, 1)["total"] > 1.9 * one["total"]


def test_summary_reports_both_settings():
    text = summary()
    assert "11 + 42 joints, T = 16" in text and "17 + 42 joints, T = 100" in text and "2 FLOPs" in text
