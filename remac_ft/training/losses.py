"""Masked reductions shared by base training and REMAC (SPEC section 3)."""

from __future__ import annotations

import torch


def masked_mean(per_step: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Per-sample mean over unmasked steps, then mean over the batch.

    ``per_step`` and ``mask`` are (B, P); the normalizer is ``max(1, sum_i m_i)`` so a
    fully masked sample contributes 0 instead of NaN.
    """
    mask = mask.to(per_step.dtype)
    per_sample = (per_step * mask).sum(-1) / mask.sum(-1).clamp(min=1.0)
    return per_sample.mean()
