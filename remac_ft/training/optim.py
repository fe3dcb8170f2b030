"""AdamW over the trainable parameters only, with linear warm-up then cosine or constant."""

from __future__ import annotations

import math

import torch


def build_optimizer(params, optim_cfg, total_steps: int):
    params = [p for p in params if p.requires_grad]
    if not params:
        raise RuntimeError("no trainable parameters were handed to the optimizer")
    opt = torch.optim.AdamW(params, lr=float(optim_cfg.lr), weight_decay=float(optim_cfg.weight_decay))
    warm = max(0, int(optim_cfg.warmup_steps))
    schedule = str(optim_cfg.schedule)
    if schedule not in ("cosine", "constant"):
        raise ValueError(f"optim.schedule must be cosine or constant, got {schedule!r}")

    def factor(step: int) -> float:
        if warm and step < warm:
            return (step + 1) / warm
        if schedule == "constant":
            return 1.0
        p = min(1.0, (step - warm) / max(1, total_steps - warm))
        return 0.5 * (1.0 + math.cos(math.pi * p))

    sched = torch.optim.lr_scheduler.LambdaLR(opt, factor)
    return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}
