"""Training delays drawn from the delays a robot met (``remac.delay_dist``), not only U{q..q_max}.

``remac.delay_dist=uniform`` (the default) is SPEC section 3's draw, d ~ U{q..q_max} with q
annealed (``schedules.sample_delays``). ``remac.delay_dist=FILE`` (a ``remac-ft robot out=``
results file, ``execution.traces``) draws d from the empirical distribution of the delays
that file measured, clipped into the trained interval: a measured delay above q_max counts
as q_max (the policy is built for at most q_max held rows), and under annealing a draw
below the current q is raised to q (the interval widens from [q_max, q_max] as in the
paper; the trace shapes the weights inside it). REMAC and training-time RTC both draw
through ``sample_training_delays``.
"""

from __future__ import annotations

from functools import lru_cache

import torch

from remac_ft.remac.schedules import delay_interval, sample_delays

UNIFORM = "uniform"


@lru_cache(maxsize=8)
def _trace_delays(path: str) -> tuple[int, ...]:
    from remac_ft.execution.traces import load_trace  # a leaf module: numpy and json only

    return tuple(load_trace(path).delays)


def check_delay_dist(spec: str) -> None:
    """Raise ValueError (naming the fix) unless ``spec`` is "uniform" or a readable trace file."""
    if spec != UNIFORM:
        _trace_delays(str(spec))


def sample_training_delays(spec: str, batch: int, progress: float, q_min: int, q_max: int, *,
                           anneal: bool = True, device=None, generator: torch.Generator | None = None,
                           rounding: str = "round") -> torch.Tensor:
    """(batch,) long delays for one training batch (``rounding``: of the annealed q, as
    ``schedules.delay_interval``)."""
    if spec == UNIFORM:
        return sample_delays(batch, progress, q_min, q_max, generator=generator, device=device, anneal=anneal,
                             rounding=rounding)
    lo, hi = delay_interval(progress, q_min, q_max, anneal, rounding)
    pool = torch.tensor(_trace_delays(str(spec)), dtype=torch.long)
    idx = torch.randint(0, len(pool), (batch,), generator=generator)
    return pool[idx].clamp(lo, hi).to(device)
