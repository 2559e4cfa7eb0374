"""Dual-stream ST-GCN++ recognizer with bidirectional temporal cross-attention (paper §3.2).

Two ST-GCN++ backbones (pyskl's design: learnable 'init' adjacency with K = 3 spatial subsets,
residual GCN unit, multi-scale TCN, residual blocks, VC data BatchNorm) encode the body and the
two hands. Each stream is pooled over joints and projected to d = 256 tokens per (strided)
frame; a linear embedding of the face feature is added to both; the streams attend to each
other over time (4 heads); temporal averaging gives a 2d fused vector for the fused head, and
each stream's mean feeds an auxiliary head.

CPU layout choices (mathematically the same model family as pyskl, chosen for speed):
the graph unit contracts the adjacency first and then mixes channels and subsets in one
``(1, K)``-strided convolution (pyskl's ``conv_pos='post'``), so there is no permute in the hot
path; the six mstcn branches share one merged 1x1 entry convolution.

``python -m sg.recognition.model --summary`` prints parameters and FLOPs.
"""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass, fields

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from sg.core.cli import NameList, make_parser
from sg.core.skeleton import HRI_LAYOUT, NTU_LAYOUT, BodyHandLayout, PartLayout, get_layout
from sg.recognition.features import FACE_CHANNELS, NUM_CHANNELS


class ModelConfigError(ValueError):
    """A model configuration is invalid; the message names the field."""


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of the dual-stream recognizer; ``paper()`` is the deployed 1.3 M model."""

    layout: str = HRI_LAYOUT.name
    in_channels: int = NUM_CHANNELS
    base_channels: int = 36
    num_stages: int = 7
    inflate_stages: tuple[int, ...] = (4, 6)
    down_stages: tuple[int, ...] = (4,)
    ch_ratio: int = 2
    tcn_dilations: tuple[int, ...] = (1, 2, 3, 4)
    d_model: int = 256
    heads: int = 4
    use_face: bool = True
    dropout: float = 0.0

    def __post_init__(self) -> None:
        get_layout(self.layout)
        object.__setattr__(self, "inflate_stages", tuple(int(s) for s in self.inflate_stages))
        object.__setattr__(self, "down_stages", tuple(int(s) for s in self.down_stages))
        object.__setattr__(self, "tcn_dilations", tuple(int(s) for s in self.tcn_dilations))
        if self.d_model % self.heads:
            raise ModelConfigError(f"ModelConfig.d_model ({self.d_model}) must be divisible by heads ({self.heads})")
        branches = len(self.tcn_dilations) + 2
        for c in self.stage_channels():
            if c // branches < 1:
                raise ModelConfigError(f"ModelConfig.base_channels: stage width {c} is too small for {branches} mstcn branches")

    @classmethod
    def paper(cls, layout: str = HRI_LAYOUT.name) -> "ModelConfig":
        """The paper's configuration: base 36, 7 stages, inflate [4, 6], down [4] (~1.3 M params)."""
        return cls(layout=layout)

    @classmethod
    def small(cls, layout: str = HRI_LAYOUT.name) -> "ModelConfig":
        """A tiny configuration for fast tests."""
        return cls(layout=layout, base_channels=12, num_stages=3, inflate_stages=(3,), down_stages=(3,),
                   d_model=32, heads=2)

    def stage_channels(self) -> list[int]:
        """Output width of each stage."""
        out, c = [], self.base_channels
        for i in range(1, self.num_stages + 1):
            if i in self.inflate_stages and i > 1:
                c *= self.ch_ratio
            out.append(c)
        return out

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        d = asdict(self)
        for k in ("inflate_stages", "down_stages", "tcn_dilations"):
            d[k] = list(d[k])
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        """Inverse of ``to_dict``; unknown keys are an error naming them."""
        known = {f.name for f in fields(cls)}
        extra = sorted(set(d) - known)
        if extra:
            raise ModelConfigError(f"ModelConfig: unknown field(s) {extra}")
        return cls(**d)


def adjacency(part: PartLayout) -> np.ndarray:
    """pyskl 'spatial' graph (3, V, V): identity, column-normalised inward, column-normalised outward.

    Entry [k, v, w] is the weight with which source joint v feeds destination joint w.
    """
    v = part.num_joints
    inward = np.zeros((v, v), np.float32)
    for child, parent in part.edges():
        inward[parent, child] = 1.0       # each child pools from its parent
    outward = inward.T.copy()              # each parent pools from its children

    def col_norm(a: np.ndarray) -> np.ndarray:
        s = a.sum(0)
        return a / np.where(s > 0, s, 1.0)[None, :]

    return np.stack([np.eye(v, dtype=np.float32), col_norm(inward), col_norm(outward)])


class GraphConv(nn.Module):
    """ST-GCN++ spatial unit: learnable adjacency ('init'), BN, internal residual, ReLU."""

    def __init__(self, cin: int, cout: int, A: np.ndarray):
        super().__init__()
        self.k, self.v = A.shape[0], A.shape[1]
        self.A = nn.Parameter(torch.from_numpy(A.copy()))
        # One conv mixes (channel, subset) pairs: the contracted tensor stores subsets innermost.
        self.conv = nn.Conv2d(cin, cout, kernel_size=(1, self.k), stride=(1, self.k))
        self.bn = nn.BatchNorm2d(cout)
        self.res = nn.Identity() if cin == cout else nn.Sequential(nn.Conv2d(cin, cout, 1), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, c, t, v = x.shape
        a = self.A.permute(1, 2, 0).reshape(v, v * self.k)   # [v, w*K + k] = A[k, v, w]
        y = torch.matmul(x, a)                                # (N, C, T, V*K)
        return F.relu(self.bn(self.conv(y)) + self.res(x))


class MultiScaleTCN(nn.Module):
    """pyskl mstcn: dilated 3-tap branches, a max-pool branch and a 1x1 branch, then 1x1 fusion."""

    def __init__(self, cin: int, cout: int, stride: int = 1, dilations: tuple[int, ...] = (1, 2, 3, 4)):
        super().__init__()
        nb = len(dilations) + 2
        mid = cout // nb
        self.widths = [cout - mid * (nb - 1)] + [mid] * (nb - 1)   # branch 0 takes the remainder
        self.stride = stride
        self.entry = nn.Conv2d(cin, cout, 1)                        # the six branch 1x1 convs, merged
        self.entry_bn = nn.BatchNorm2d(cout - self.widths[-1])      # all but the plain 1x1 branch
        self.temporal = nn.ModuleList(
            nn.Conv2d(w, w, (3, 1), stride=(stride, 1), padding=(d, 0), dilation=(d, 1))
            for w, d in zip(self.widths, dilations)
        )
        self.pool = nn.MaxPool2d((3, 1), stride=(stride, 1), padding=(1, 0))
        self.bn = nn.BatchNorm2d(cout)
        self.fuse = nn.Conv2d(cout, cout, 1)
        self.fuse_bn = nn.BatchNorm2d(cout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.entry(x)
        act = F.relu(self.entry_bn(y[:, : -self.widths[-1]]))
        plain = y[:, -self.widths[-1]:, :: self.stride]
        parts = torch.split(act, self.widths[:-1], dim=1)
        outs = [conv(p) for conv, p in zip(self.temporal, parts)] + [self.pool(parts[-1]), plain]
        return self.fuse_bn(self.fuse(F.relu(self.bn(torch.cat(outs, dim=1)))))


class STGCNBlock(nn.Module):
    """GCN unit, multi-scale TCN, block residual (identity or strided 1x1 conv + BN)."""

    def __init__(self, cin: int, cout: int, A: np.ndarray, stride: int, residual: bool, dilations: tuple[int, ...]):
        super().__init__()
        self.gcn = GraphConv(cin, cout, A)
        self.tcn = MultiScaleTCN(cout, cout, stride, dilations)
        if not residual:
            self.res = None
        elif cin == cout and stride == 1:
            self.res = nn.Identity()
        else:
            self.res = nn.Sequential(nn.Conv2d(cin, cout, 1, stride=(stride, 1)), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.tcn(self.gcn(x))
        return F.relu(y if self.res is None else y + self.res(x))


class STGCNBackbone(nn.Module):
    """ST-GCN++ backbone for one stream: (N, T, V, C) -> (N, C_out, T', V)."""

    def __init__(self, config: ModelConfig, part: PartLayout):
        super().__init__()
        A = adjacency(part)
        v, cin = part.num_joints, config.in_channels
        self.data_bn = nn.BatchNorm1d(v * cin)
        blocks, c = [], cin
        for i, cout in enumerate(config.stage_channels(), start=1):
            stride = 2 if i in config.down_stages else 1
            blocks.append(STGCNBlock(c, cout, A, stride, residual=i > 1, dilations=config.tcn_dilations))
            c = cout
        self.blocks = nn.Sequential(*blocks)
        self.out_channels = c

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, t, v, c = x.shape
        x = self.data_bn(x.permute(0, 2, 3, 1).reshape(n, v * c, t))        # (N, V*C, T)
        x = x.view(n, v, c, t).permute(0, 2, 3, 1).contiguous()            # (N, C, T, V)
        return self.blocks(x)


class DualStreamGCN(nn.Module):
    """Body and hand ST-GCN++ streams, temporal cross-attention, fused + auxiliary heads."""

    def __init__(self, config: ModelConfig, num_classes: int):
        super().__init__()
        if num_classes < 2:
            raise ModelConfigError(f"DualStreamGCN: num_classes must be >= 2, got {num_classes}")
        self.config = config
        self.num_classes = num_classes
        layout: BodyHandLayout = get_layout(config.layout)
        self.layout = layout
        d = config.d_model
        self.body_backbone = STGCNBackbone(config, layout.body)
        self.hand_backbone = STGCNBackbone(config, layout.hands)
        self.body_proj = nn.Sequential(nn.Linear(self.body_backbone.out_channels, d), nn.LayerNorm(d))
        self.hand_proj = nn.Sequential(nn.Linear(self.hand_backbone.out_channels, d), nn.LayerNorm(d))
        self.face_proj = nn.Linear(FACE_CHANNELS, d) if config.use_face else None
        self.body_attn = nn.MultiheadAttention(d, config.heads, dropout=config.dropout, batch_first=True)
        self.hand_attn = nn.MultiheadAttention(d, config.heads, dropout=config.dropout, batch_first=True)
        self.body_attn_norm = nn.LayerNorm(d)
        self.hand_attn_norm = nn.LayerNorm(d)
        self.dropout = nn.Dropout(config.dropout)
        self.fused_head = nn.Linear(2 * d, num_classes)
        self.body_head = nn.Linear(d, num_classes)
        self.hand_head = nn.Linear(d, num_classes)
        for head in (self.fused_head, self.body_head, self.hand_head):
            nn.init.normal_(head.weight, std=0.01)
            nn.init.zeros_(head.bias)

    def heads(self) -> list[nn.Linear]:
        """The three classifier heads (fused, body, hand)."""
        return [self.fused_head, self.body_head, self.hand_head]

    def backbone_parameters(self) -> list[nn.Parameter]:
        """Every parameter except the three classifier heads (what a head-only warm-up freezes)."""
        head_ids = {id(p) for h in self.heads() for p in h.parameters()}
        return [p for p in self.parameters() if id(p) not in head_ids]

    def forward(self, body_feats: torch.Tensor, hand_feats: torch.Tensor, face: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(N,T,Jb,9), (N,T,42,9), (N,T,3) -> fused (N,K), body (N,K), hand (N,K) logits."""
        fb = self.body_proj(self.body_backbone(body_feats).mean(-1).transpose(1, 2))   # (N, T', d)
        fh = self.hand_proj(self.hand_backbone(hand_feats).mean(-1).transpose(1, 2))   # (N, T', d)
        if self.face_proj is not None:
            face_t = F.adaptive_avg_pool1d(face.transpose(1, 2), fb.shape[1]).transpose(1, 2)  # (N, T', 3)
            e = self.face_proj(face_t)
            fb, fh = fb + e, fh + e
        b2 = self.body_attn_norm(fb + self.body_attn(fb, fh, fh, need_weights=False)[0])
        h2 = self.hand_attn_norm(fh + self.hand_attn(fh, fb, fb, need_weights=False)[0])
        zb, zh = self.dropout(b2.mean(1)), self.dropout(h2.mean(1))
        return self.fused_head(torch.cat([zb, zh], dim=1)), self.body_head(zb), self.hand_head(zh)


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def count_flops(model: DualStreamGCN, T: int, persons: int = 1) -> dict[str, float]:
    """FlopCounterMode totals for one window (multiply-add = 2 FLOPs), split by module."""
    from torch.utils.flop_counter import FlopCounterMode

    layout = model.layout
    n = persons
    body = torch.zeros(n, T, layout.body.num_joints, NUM_CHANNELS)
    hands = torch.zeros(n, T, layout.hands.num_joints, NUM_CHANNELS)
    face = torch.zeros(n, T, FACE_CHANNELS)
    was_training = model.training
    model.eval()
    # The fused attention kernel is not counted by FlopCounterMode on CPU; the math path is.
    with torch.no_grad(), FlopCounterMode(display=False) as counter, \
            torch.nn.attention.sdpa_kernel(torch.nn.attention.SDPBackend.MATH):
        model(body, hands, face)
    model.train(was_training)
    per_module = counter.get_flop_counts()
    total = float(counter.get_total_flops())

    def part(prefix: str) -> float:
        return float(sum(sum(v.values()) for k, v in per_module.items() if k.split(".")[-1] == prefix or k.endswith("." + prefix)))

    return {"total": total, "body_backbone": part("body_backbone"), "hand_backbone": part("hand_backbone")}


def summary(num_classes_hri: int = 10, num_classes_ntu: int = 60) -> str:
    """Markdown table of parameters and FLOPs at the deployed and NTU settings (paper Table 2)."""
    rows = []
    settings = [
        ("deployed: 11 + 42 joints, T = 16, 1 person", HRI_LAYOUT.name, num_classes_hri, 16, 1),
        ("NTU: 17 + 42 joints, T = 16, 1 person", NTU_LAYOUT.name, num_classes_ntu, 16, 1),
        ("NTU: 17 + 42 joints, T = 100, 1 person", NTU_LAYOUT.name, num_classes_ntu, 100, 1),
        ("NTU: 17 + 42 joints, T = 100, 2 persons", NTU_LAYOUT.name, num_classes_ntu, 100, 2),
    ]
    for name, layout, k, t, m in settings:
        torch.manual_seed(0)
        model = DualStreamGCN(ModelConfig.paper(layout), k)
        fl = count_flops(model, t, m)
        rows.append(f"| {name} | {k} | {count_parameters(model):,} | {fl['total'] / 1e9:.3f} | {fl['total'] / 2e9:.3f} "
                    f"| {fl['body_backbone'] / 1e9:.3f} | {fl['hand_backbone'] / 1e9:.3f} | 1 |")
    head = ("| setting | classes | parameters | GFLOPs (FlopCounterMode, 1 multiply-add = 2 FLOPs) | GMACs "
            "| body backbone GFLOPs | hand backbone GFLOPs | passes per prediction |\n|---|---|---|---|---|---|---|---|")
    cfg = ModelConfig.paper()
    note = (f"\nConfig `paper`: base {cfg.base_channels}, {cfg.num_stages} stages, inflate {list(cfg.inflate_stages)}, "
            f"down {list(cfg.down_stages)}, d = {cfg.d_model}, {cfg.heads} heads, face embedding on. "
            "Persons > 1 are counted as a batch (pyskl's M persons averaged at the logits). "
            "BatchNorm, activations and pooling are not counted.")
    return head + "\n" + "\n".join(rows) + note


def build_parser() -> argparse.ArgumentParser:
    """The ``python -m sg.recognition.model`` argument parser."""
    from sg.core.types import ALL_CLASSES

    parser = make_parser("python -m sg.recognition.model", "SocioGesture dual-stream recognizer: architecture summary "
                                                 "(paper Table 2; docs/protocols.md, P2).")
    parser.add_argument("--summary", action="store_true", help="print parameters and FLOPs (paper Table 2 layout)")
    parser.add_argument("--classes", nargs="+", action=NameList, default=[str(len(ALL_CLASSES))], metavar="NAME",
                        help="classes of the deployed model, space- or comma-separated, or a count N for the first N "
                             "of the vocabulary")
    parser.add_argument("--ntu-classes", type=int, default=60, help="classes at the NTU setting")
    return parser


def main(argv: list[str] | None = None) -> int:
    """CLI: ``python -m sg.recognition.model --summary``."""
    import sys

    from sg.core.types import ALL_CLASSES

    parser = build_parser()
    args = parser.parse_args(argv)
    if not args.summary:
        parser.print_help()
        return 0
    names = args.classes
    count = int(names[0]) if len(names) == 1 and names[0].isdigit() else len(names)
    unknown = [n for n in names if not n.isdigit() and n not in ALL_CLASSES]
    if unknown or count < 2:
        print(f"error: --classes {' '.join(names)}: need 2 or more classes of {', '.join(ALL_CLASSES)} (or a count "
              "N >= 2)", file=sys.stderr)
        return 2
    torch.set_num_threads(max(1, torch.get_num_threads()))
    print(summary(count, args.ntu_classes))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
