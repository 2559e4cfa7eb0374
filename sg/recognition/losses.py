"""Training objectives (paper Eqs. 2, 4, 5): supervised, occluded-view and consistency terms."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

TRAINING_MODES = ("standard", "occlusion_aug", "occlusion_consistency")

Logits = tuple[torch.Tensor, torch.Tensor, torch.Tensor]   # fused, body, hand


@dataclass(frozen=True)
class LossConfig:
    """Loss weights (Table 7)."""

    aux_weight: float = 0.3         # lambda_aux, Eq. 2
    occ_weight: float = 0.5         # alpha_occ, Eq. 5
    cons_weight: float = 0.5        # alpha_cons, Eq. 5
    temperature: float = 2.0        # tau, Eq. 4
    cons_warmup_epochs: int = 20    # E_w, Eq. 5


def supervised_loss(logits: Logits, target: torch.Tensor, aux_weight: float = 0.3) -> torch.Tensor:
    """Eq. 2: CE(fused) + lambda_aux (CE(body) + CE(hand))."""
    fused, body, hand = (x.float() for x in logits)
    return F.cross_entropy(fused, target) + aux_weight * (F.cross_entropy(body, target) + F.cross_entropy(hand, target))


def consistency_loss(clean_fused: torch.Tensor, occ_fused: torch.Tensor, temperature: float = 2.0) -> torch.Tensor:
    """Eq. 4: tau^2 KL(sg(p_clean^tau) || p_occ^tau), averaged over the batch."""
    log_p_clean = F.log_softmax(clean_fused.detach().float() / temperature, dim=-1)
    log_p_occ = F.log_softmax(occ_fused.float() / temperature, dim=-1)
    kl = F.kl_div(log_p_occ, log_p_clean, reduction="batchmean", log_target=True)
    return temperature ** 2 * kl


def consistency_ramp(epoch: int, warmup_epochs: int = 20) -> float:
    """rho(e) = min(1, e / E_w)."""
    return 1.0 if warmup_epochs <= 0 else min(1.0, epoch / warmup_epochs)


def total_loss(mode: str, clean: Logits, occ: Logits | None, target: torch.Tensor, epoch: int,
               config: LossConfig = LossConfig()) -> tuple[torch.Tensor, dict[str, float]]:
    """Eq. 5 for a training mode; returns the loss and its terms (floats, for logging)."""
    if mode not in TRAINING_MODES:
        raise ValueError(f"unknown training mode {mode!r}; choose from {list(TRAINING_MODES)}")
    l_clean = supervised_loss(clean, target, config.aux_weight)
    parts = {"clean": float(l_clean.detach())}
    loss = l_clean
    if mode != "standard":
        if occ is None:
            raise ValueError(f"training mode {mode!r} needs the occluded view's logits")
        l_occ = supervised_loss(occ, target, config.aux_weight)
        loss = loss + config.occ_weight * l_occ
        parts["occ"] = float(l_occ.detach())
        if mode == "occlusion_consistency":
            l_cons = consistency_loss(clean[0], occ[0], config.temperature)
            loss = loss + consistency_ramp(epoch, config.cons_warmup_epochs) * config.cons_weight * l_cons
            parts["cons"] = float(l_cons.detach())
    parts["total"] = float(loss.detach())
    return loss, parts
