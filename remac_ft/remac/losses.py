"""REMAC's losses (eq. 3, 5, 6), per sample, summed over D, averaged over unmasked steps.

With u_tilde computed at the same input x, m(u - u_tilde) - m(u_hat - u_tilde) equals
m(u - u_hat), so L_delta equals L_m in value and in gradient: the Delta term acts as a
reweighting of L_m. Both are computed exactly as written and logged (tests state the
identity); the benchmark shows what the term does in practice.
"""

from __future__ import annotations

import torch

from remac_ft.policies.base import residual
from remac_ft.training.losses import masked_mean


CHARBONNIER_EPS = 1e-3  # the released code's


def charbonnier(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-timestep Charbonnier residual (B, P): sum over D of sqrt((u_hat - u)^2 + eps^2)."""
    return ((pred - target).pow(2) + CHARBONNIER_EPS ** 2).sqrt().sum(-1)


def masked_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, norm: str,
                robust: bool = False) -> torch.Tensor:
    """L_m = mean_b [ sum_i m_i r(u_hat_i - u_i) / max(1, sum_i m_i) ]; ``robust``: r = Charbonnier."""
    return masked_mean(charbonnier(pred, target) if robust else residual(pred, target, norm), mask)


def keep_loss(pred: torch.Tensor, base_pred: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """The released code's keep term: mean over (B, P, D) of (u_hat - u~)^2 on the rows
    ``keep`` (B, P) = 1 - m_d: the prefix rows' output anchored to the frozen base."""
    return ((pred - base_pred).pow(2) * keep[..., None].to(pred.dtype)).mean()


def delta_loss(pred: torch.Tensor, target: torch.Tensor, base_pred: torch.Tensor, mask: torch.Tensor,
               norm: str) -> torch.Tensor:
    """L_delta = mean_b [ sum_i r(m_i (u_i - u~_i) - m_i (u_hat_i - u~_i)) / max(1, sum_i m_i) ]."""
    m = mask.unsqueeze(-1).to(pred.dtype)
    a = m * (target - base_pred)
    b = m * (pred - base_pred)
    return masked_mean(residual(b, a, norm), mask)
