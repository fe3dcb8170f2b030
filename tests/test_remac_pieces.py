"""REMAC's small functions on known values (SPEC section 3)."""

import math

import pytest
import torch

from remac_ft.policies.base import delay_mask
from remac_ft.remac.losses import delta_loss, masked_loss
from remac_ft.remac.schedules import delay_interval, sample_delays, sigma_at
from remac_ft.training.losses import masked_mean


def test_prefix_mask_known_values():
    m = delay_mask(torch.tensor([0, 2, 5]), 5)
    assert m.tolist() == [[1, 1, 1, 1, 1], [0, 0, 1, 1, 1], [0, 0, 0, 0, 0]]
    assert delay_mask(3, 4, batch=2).tolist() == [[0, 0, 0, 1], [0, 0, 0, 1]]


def test_masked_mean_uses_max_one_and_excludes_padding():
    per_step = torch.tensor([[1.0, 2.0, 3.0, 4.0], [5.0, 5.0, 5.0, 5.0]])
    mask = torch.tensor([[0, 1, 1, 0], [0, 0, 0, 0]], dtype=torch.float)  # sample 2 fully masked
    # sample 1: (2 + 3) / 2 = 2.5 ; sample 2: 0 / max(1, 0) = 0 -> batch mean 1.25
    assert masked_mean(per_step, mask).item() == pytest.approx(1.25)


def test_masked_loss_l2_and_l1_sum_over_action_dim():
    pred = torch.zeros(1, 2, 3)
    target = torch.tensor([[[1.0, 2.0, 2.0], [1.0, 0.0, 0.0]]])
    mask = torch.tensor([[1.0, 0.0]])
    assert masked_loss(pred, target, mask, "l2").item() == pytest.approx(9.0)
    assert masked_loss(pred, target, mask, "l1").item() == pytest.approx(5.0)


def test_delta_loss_equals_masked_loss_in_value_and_gradient():
    """SPEC: with u~ at the same input, L_delta == L_m in value and gradient."""
    torch.manual_seed(0)
    target = torch.randn(4, 6, 3)
    base = torch.randn(4, 6, 3)
    mask = delay_mask(torch.tensor([0, 1, 3, 6]), 6)
    mask[0, 5] = 0  # a padded step
    for norm in ("l2", "l1"):
        p1 = torch.randn(4, 6, 3, requires_grad=True)
        p2 = p1.detach().clone().requires_grad_(True)
        lm = masked_loss(p1, target, mask, norm)
        ld = delta_loss(p2, target, base, mask, norm)
        assert torch.allclose(lm, ld, atol=1e-6)
        lm.backward()
        ld.backward()
        assert torch.allclose(p1.grad, p2.grad, atol=1e-6)


def test_delay_interval_widens_from_qmax_to_qmin():
    assert delay_interval(0.0, 0, 4) == (4, 4)
    assert delay_interval(0.5, 0, 4) == (2, 4)
    assert delay_interval(1.0, 0, 4) == (0, 4)
    assert delay_interval(1.0, 1, 8) == (1, 8)
    assert delay_interval(0.0, 0, 4, anneal=False) == (0, 4)  # the whole interval from the start
    with pytest.raises(ValueError):
        delay_interval(0.0, 5, 4)


def test_sample_delays_stay_in_interval_and_cover_it():
    g = torch.Generator().manual_seed(0)
    d = sample_delays(5000, 0.5, 0, 4, generator=g)
    assert d.min().item() == 2 and d.max().item() == 4
    assert set(d.tolist()) == {2, 3, 4}
    assert (sample_delays(100, 0.0, 0, 4, generator=g) == 4).all()
    assert set(sample_delays(500, 0.0, 0, 4, generator=g, anneal=False).tolist()) == {0, 1, 2, 3, 4}


def test_sigma_schedules_known_values():
    assert sigma_at(0.1, "piecewise_linear", 0.2, 0.8) == 1.0
    assert sigma_at(0.5, "piecewise_linear", 0.2, 0.8) == pytest.approx(0.5)
    assert sigma_at(0.9, "piecewise_linear", 0.2, 0.8) == 0.0
    assert sigma_at(0.25, "linear") == pytest.approx(0.75)
    assert sigma_at(0.5, "cosine") == pytest.approx(0.5)
    assert sigma_at(0.0, "cosine") == pytest.approx(1.0)
    assert sigma_at(1.0, "cosine") == pytest.approx(0.0, abs=1e-12)
    assert sigma_at(0.7, "constant", value=0.0) == 0.0
    assert sigma_at(0.7, "constant", value=1.0) == 1.0
    with pytest.raises(ValueError, match="unknown sigma schedule"):
        sigma_at(0.5, "exp")
    assert math.isclose(sigma_at(2.0, "linear"), 0.0)
