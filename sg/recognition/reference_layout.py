"""The recognizer's units as pyskl writes them: the naive reference that ``sg.recognition.bench`` times ours against.

``model.py`` lays the ST-GCN++ units out for the CPU (the adjacency contracted by one matmul into a
tensor whose subsets are innermost, then a ``(1, K)``-strided convolution; the six mstcn branch entry
convolutions merged into one). pyskl writes the same functions plainly: an einsum into a
(N, K, C, T, V) tensor reshaped for a 1x1 convolution (``unit_gcn`` with ``conv_pos='post'``), and
one 1x1 convolution + BatchNorm per mstcn branch. ``reference_layout(model)`` is a copy of a model
with every unit rewritten that way and the weights carried over, so both compute the same outputs
(tested to float precision) and the bench's comparison is of layout alone.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from sg.recognition.model import DualStreamGCN, GraphConv, MultiScaleTCN


class ReferenceGraphConv(nn.Module):
    """pyskl ``unit_gcn`` (adaptive 'init', conv_pos 'post'): einsum over subsets, then a 1x1 convolution."""

    def __init__(self, unit: GraphConv):
        super().__init__()
        cout, cin, _, k = unit.conv.weight.shape
        self.k = k
        self.A = nn.Parameter(unit.A.detach().clone())
        like = {"dtype": unit.conv.weight.dtype, "device": unit.conv.weight.device}
        self.conv = nn.Conv2d(k * cin, cout, 1, **like)
        with torch.no_grad():     # ours: weight[o, c, 0, k]; pyskl's input channel is k * cin + c
            self.conv.weight.copy_(unit.conv.weight.permute(0, 3, 1, 2).reshape(cout, k * cin, 1, 1))
            self.conv.bias.copy_(unit.conv.bias)
        self.bn = copy.deepcopy(unit.bn)
        self.res = copy.deepcopy(unit.res)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, c, t, v = x.shape
        y = torch.einsum("nctv,kvw->nkctw", x, self.A).reshape(n, self.k * c, t, v)
        return F.relu(self.bn(self.conv(y)) + self.res(x))


class ReferenceMultiScaleTCN(nn.Module):
    """pyskl ``mstcn``: each branch its own 1x1 convolution and BatchNorm, then BN, ReLU and the 1x1 fusion."""

    def __init__(self, unit: MultiScaleTCN):
        super().__init__()
        widths, cin = unit.widths, unit.entry.in_channels
        starts = [sum(widths[:i]) for i in range(len(widths))]
        like = {"dtype": unit.entry.weight.dtype, "device": unit.entry.weight.device}
        self.branches = nn.ModuleList()
        for i, (w, s) in enumerate(zip(widths, starts)):
            entry = nn.Conv2d(cin, w, 1, stride=(unit.stride, 1) if i == len(widths) - 1 else 1, **like)
            with torch.no_grad():
                entry.weight.copy_(unit.entry.weight[s:s + w])
                entry.bias.copy_(unit.entry.bias[s:s + w])
            if i == len(widths) - 1:                         # the plain 1x1 branch
                self.branches.append(entry)
                continue
            bn = nn.BatchNorm2d(w, **like)
            _copy_bn_slice(bn, unit.entry_bn, s, w)
            tail = unit.temporal[i] if i < len(unit.temporal) else unit.pool
            self.branches.append(nn.Sequential(entry, bn, nn.ReLU(), copy.deepcopy(tail)))
        self.bn = copy.deepcopy(unit.bn)
        self.fuse = copy.deepcopy(unit.fuse)
        self.fuse_bn = copy.deepcopy(unit.fuse_bn)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.cat([branch(x) for branch in self.branches], dim=1)
        return self.fuse_bn(self.fuse(F.relu(self.bn(y))))


def _copy_bn_slice(dst: nn.BatchNorm2d, src: nn.BatchNorm2d, start: int, width: int) -> None:
    with torch.no_grad():
        for name in ("weight", "bias", "running_mean", "running_var"):
            getattr(dst, name).copy_(getattr(src, name)[start:start + width])
        dst.num_batches_tracked.copy_(src.num_batches_tracked)
    dst.eps, dst.momentum = src.eps, src.momentum


def reference_layout(model: DualStreamGCN) -> DualStreamGCN:
    """A copy of ``model`` with every graph and temporal unit in pyskl's layout, computing the same function."""
    ref = copy.deepcopy(model)
    for backbone in (ref.body_backbone, ref.hand_backbone):
        for block in backbone.blocks:
            block.gcn = ReferenceGraphConv(block.gcn)
            block.tcn = ReferenceMultiScaleTCN(block.tcn)
    return ref
