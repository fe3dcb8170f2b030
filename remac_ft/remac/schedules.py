"""Delay sampling over the annealed interval and the sigma curriculum schedules.

Delay interval (paper section 3.3): d ~ U{q, ..., q_max} per training sample, with q
annealed linearly from q_max down to q_min over training. The paper calls the interval
"shrinking", but its formula makes it *widen* from [q_max, q_max] to [q_min, q_max];
SPEC section 3 says to implement the formula, and we do.

sigma (eq. 4): the probability that a sample keeps its ground-truth chunk (gamma = 1);
annealed from 1 (all ground truth) to 0 (all self-conditioned).
"""

from __future__ import annotations

import math

import torch

SIGMA_SCHEDULES = ("piecewise_linear", "linear", "cosine", "constant", "ramp_hold")


def epoch_progress(progress: float, epochs: int) -> float:
    """Progress counted in ``epochs`` whole epochs (the released code anneals per epoch):
    floor(E p) / E; ``epochs=0`` leaves it per step."""
    if epochs <= 0:
        return float(progress)
    return math.floor(min(max(float(progress), 0.0), 1.0) * epochs) / epochs


def delay_interval(progress: float, q_min: int, q_max: int, anneal: bool = True,
                   rounding: str = "round") -> tuple[int, int]:
    """[q, q_max] at training progress in [0, 1]: q = round(q_max - (q_max - q_min) * progress).

    ``anneal=False`` (an option, not the paper's) keeps the whole [q_min, q_max] from the
    start. Under the annealed interval a chunk row i enters the masked loss only when
    d <= i, so the first rows are trained least (row 0 only once q reaches 0, at the end):
    the option measures what that costs at small delays.
    """
    if not 0 <= q_min <= q_max:
        raise ValueError(f"need 0 <= q_min <= q_max, got q_min={q_min}, q_max={q_max}")
    if not anneal:
        return int(q_min), int(q_max)
    p = min(max(float(progress), 0.0), 1.0)
    q = q_max - (q_max - q_min) * p
    q = int(math.floor(q + 1e-9)) if rounding == "floor" else int(round(q))  # floor: the released code's
    return q, int(q_max)


def sample_delays(batch: int, progress: float, q_min: int, q_max: int,
                  generator: torch.Generator | None = None, device=None, anneal: bool = True,
                  rounding: str = "round") -> torch.Tensor:
    lo, hi = delay_interval(progress, q_min, q_max, anneal, rounding)
    return torch.randint(lo, hi + 1, (batch,), generator=generator, device=device)


def sigma_at(progress: float, schedule: str = "piecewise_linear", warmup: float = 0.2,
             end: float = 0.8, value: float = 1.0, final: float = 0.0, hold: float = 0.0) -> float:
    """sigma(progress). piecewise_linear: 1 until ``warmup``, linear to 0 at ``end``, then 0.
    ramp_hold (the released code's piecewise schedule): 1 -> ``value`` over ``warmup``, held
    for ``hold``, then linear to ``final`` at the end."""
    p = min(max(float(progress), 0.0), 1.0)
    if schedule == "ramp_hold":
        if warmup > 0 and p < warmup:
            return 1.0 - (1.0 - value) * p / warmup
        t = min(max((p - warmup - hold) / max(1e-9, 1.0 - warmup - hold), 0.0), 1.0)
        return float(min(max(value + (final - value) * t, 0.0), 1.0))
    if schedule == "piecewise_linear":
        if not 0 <= warmup < end <= 1:
            raise ValueError(f"piecewise_linear needs 0 <= sigma_warmup < sigma_end <= 1, got {warmup}, {end}")
        if p <= warmup:
            return 1.0
        if p >= end:
            return 0.0
        return 1.0 - (p - warmup) / (end - warmup)
    if schedule == "linear":
        return 1.0 - p
    if schedule == "cosine":
        return 0.5 * (1.0 + math.cos(math.pi * p))
    if schedule == "constant":
        if not 0 <= value <= 1:
            raise ValueError(f"sigma_value must be in [0, 1], got {value}")
        return float(value)
    raise ValueError(f"unknown sigma schedule {schedule!r}; valid: {', '.join(SIGMA_SCHEDULES)}")
