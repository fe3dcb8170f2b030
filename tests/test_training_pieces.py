"""The optimiser's warm-up / cosine factor and the base trainer's EMA (issue 33): known
values, so a changed formula fails."""

from __future__ import annotations

import math

import pytest
import torch
from omegaconf import OmegaConf
from torch import nn

from remac_ft.config.schema import TrainConfig
from remac_ft.training.module import PolicyTrainingModule
from remac_ft.training.optim import build_optimizer


def _lrs(schedule, warm, total, steps, lr=0.1):
    cfg = OmegaConf.structured(TrainConfig).optim
    cfg.lr, cfg.warmup_steps, cfg.schedule = lr, warm, schedule
    w = nn.Parameter(torch.zeros(2))
    out = build_optimizer([w], cfg, total)
    opt, sched = out["optimizer"], out["lr_scheduler"]["scheduler"]
    assert out["lr_scheduler"]["interval"] == "step"
    seen = []
    for _ in range(steps):
        seen.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    return seen


def test_warmup_then_cosine_known_values():
    lrs = _lrs("cosine", 4, 12, 13)
    expected = [0.1 * (s + 1) / 4 for s in range(4)]
    expected += [0.1 * 0.5 * (1 + math.cos(math.pi * (s - 4) / 8)) for s in range(4, 13)]
    assert lrs == pytest.approx(expected, abs=1e-12)
    assert lrs[3] == pytest.approx(0.1) and lrs[8] == pytest.approx(0.05) and lrs[12] == pytest.approx(0.0, abs=1e-12)


def test_no_warmup_and_constant():
    assert _lrs("cosine", 0, 10, 3) == pytest.approx([0.1, 0.1 * 0.5 * (1 + math.cos(math.pi / 10)),
                                                      0.1 * 0.5 * (1 + math.cos(math.pi * 2 / 10))])
    assert _lrs("constant", 2, 10, 5) == pytest.approx([0.05, 0.1, 0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match="cosine or constant"):
        _lrs("linear", 0, 10, 1)
    cfg = OmegaConf.structured(TrainConfig).optim
    with pytest.raises(RuntimeError, match="no trainable parameters"):
        build_optimizer([nn.Parameter(torch.zeros(1), requires_grad=False)], cfg, 10)


class _Tiny(nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(2, 2)
        self.register_buffer("count", torch.zeros((), dtype=torch.long))


def test_ema_update_and_export():
    cfg = OmegaConf.structured(TrainConfig)
    cfg.ema, cfg.ema_decay = True, 0.9
    pol = _Tiny()
    module = PolicyTrainingModule(pol, cfg, 10)
    w0 = pol.lin.weight.detach().clone()
    module.on_train_batch_end(None, None, 0)  # the first batch: the EMA starts as a copy
    assert torch.equal(module.ema["lin.weight"], w0)
    with torch.no_grad():
        pol.lin.weight.add_(1.0)
        pol.count.fill_(7)
    module.on_train_batch_end(None, None, 1)
    assert torch.allclose(module.ema["lin.weight"], 0.9 * w0 + 0.1 * (w0 + 1.0), atol=1e-7)
    assert int(module.ema["count"]) == 7  # integer buffers are copied, not averaged
    assert module.final_state_dict() is module.ema
    ckpt = {}
    module.on_save_checkpoint(ckpt)
    again = PolicyTrainingModule(_Tiny(), cfg, 10)
    again.on_load_checkpoint(ckpt)
    assert torch.equal(again.final_state_dict()["lin.weight"], module.ema["lin.weight"])
    cfg.ema = False
    plain = PolicyTrainingModule(pol, cfg, 10)
    plain.on_train_batch_end(None, None, 0)
    assert plain.ema is None and torch.equal(plain.final_state_dict()["lin.weight"], pol.lin.weight)
