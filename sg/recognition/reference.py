"""The recognizer computed the naive way: pyskl's NCHW convolutions on the same modules and weights.

``sg.recognition.model`` computes each unit as a GEMM on channels-last activations. This module
computes the identical function the way pyskl writes it (activations (N, C, T, V), ``Conv2d``
temporal kernels, ``(1, K)``-strided graph convolution), so that the fast layout can be checked
against it (tests compare outputs and gradients in float64) and timed against it
(``sg.recognition.bench``). It is not used for training or inference.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from sg.recognition.model import DualStreamGCN, GraphConv, MultiScaleTCN, STGCNBackbone, STGCNBlock


def graph_conv(m: GraphConv, x: torch.Tensor) -> torch.Tensor:
    """(N, C, T, V) -> (N, C_out, T, V)."""
    v = x.shape[-1]
    a = m.A.permute(1, 2, 0).reshape(v, v * m.k)                 # [v, w*K + k] = A[k, v, w]
    return F.relu(m.bn(m.conv(torch.matmul(x, a))) + m.res(x))


def temporal(m: MultiScaleTCN, x: torch.Tensor) -> torch.Tensor:
    """(N, C, T, V) -> (N, C_out, T / stride, V)."""
    y = m.entry(x)
    act = F.relu(m.entry_bn(y[:, : -m.widths[-1]]))
    plain = y[:, -m.widths[-1]:, :: m.stride]
    parts = torch.split(act, m.widths[:-1], dim=1)
    outs = [conv(p) for conv, p in zip(m.temporal, parts)] + [m.pool(parts[-1]), plain]
    return m.fuse_bn(m.fuse(F.relu(m.bn(torch.cat(outs, dim=1)))))


def block(m: STGCNBlock, x: torch.Tensor) -> torch.Tensor:
    """(N, C, T, V) -> (N, C_out, T / stride, V)."""
    y = temporal(m.tcn, graph_conv(m.gcn, x))
    return F.relu(y if m.res is None else y + m.res(x))


def backbone(m: STGCNBackbone, x: torch.Tensor) -> torch.Tensor:
    """(N, T, V, C) -> (N, T', V, C_out), as ``STGCNBackbone.forward``."""
    n, t, v, c = x.shape
    x = m.data_bn(x.permute(0, 2, 3, 1).reshape(n, v * c, t))
    x = x.view(n, v, c, t).permute(0, 2, 3, 1).contiguous()          # (N, C, T, V)
    for b in m.blocks:
        x = block(b, x)
    return x.permute(0, 2, 3, 1)


class ReferenceForward(nn.Module):
    """``model``'s forward pass through the NCHW reference backbones (shares the parameters)."""

    def __init__(self, model: DualStreamGCN):
        super().__init__()
        self.model = model

    def forward(self, body: torch.Tensor, hands: torch.Tensor, face: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Same inputs and outputs as ``DualStreamGCN.forward``."""
        return self.model.fuse_streams(backbone(self.model.body_backbone, body),
                                       backbone(self.model.hand_backbone, hands), face)
