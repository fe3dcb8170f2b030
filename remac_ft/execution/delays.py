"""Inference delays: which (d, h) pairs are valid, and the delay models of the evaluation.

In the asynchronous protocol (SPEC section 5) every query has a *true* delay (how many
steps pass before its chunk arrives) and an *estimate* (the delay the policy is told, used
for prefix holding and RTC's weights). The paper's robustness study fixes the true delay
and corrupts the estimate; a real robot measures the delay after the fact and feeds back
the maximum over a recent window. The models here:

* ``fixed``: true = estimate = d.
* ``noisy``: true = d; estimate uniform in {d-1, d, d+1}, clipped to [0, P-h].
* ``spiky``: true = d; with probability 0.1 the estimate is the largest valid delay P-h.
* ``window_max``: a fixed true delay would make the window estimate trivially d, so the
  true delay jitters uniformly in {d-1, d, d+1} (clipped to the valid range
  [0, min(h, P-h)]); the estimate is the maximum of the last ``window`` *measured* (true)
  delays of earlier queries, and the nominal d while nothing has been measured yet.

The estimate never exceeds P - h: that is the longest prefix a query can carry.

``replay`` (a recorded trace of real delays, beyond d <= min(h, P - h)) is not one of these
per-query models: it runs on ``execution.schedule.ChunkQueue``, the state machine of the
real-time loops (``execution.executor.run_episodes(trace=...)``).
"""

from __future__ import annotations

import numpy as np

# one definition of the valid (d, h) pairs and the model names, shared with config checks
from remac_ft.config.loader import DELAY_MODELS, ConfigError, valid_horizons  # noqa: F401
from remac_ft.config.loader import check_async_pair as check_pair
from remac_ft.execution.estimate import WindowMax  # noqa: F401  (RTC's rule, one definition)

SPIKE_PROB = 0.1


def pair_error(delay: int, horizon: int, chunk_size: int) -> str | None:
    """Why (d, h) is not a valid async setting for chunk size P (the config's rule), or None."""
    try:
        check_pair(delay, horizon, chunk_size)
    except ConfigError as ex:
        return str(ex)
    return None


class DelayModel:
    """One episode's sequence of (true delay, estimate), one pair per query after the first."""

    def __init__(self, kind: str, delay: int, chunk_size: int, horizon: int,
                 rng: np.random.Generator, window: int = 5):
        if kind not in DELAY_MODELS or kind == "replay":
            raise ValueError(f"unknown per-query delay_model {kind!r}; valid: "
                             f"{', '.join(m for m in DELAY_MODELS if m != 'replay')} (replay runs from a trace)")
        check_pair(delay, horizon, chunk_size)
        self.kind = kind
        self.d = int(delay)
        self.max_estimate = int(chunk_size) - int(horizon)
        self.max_true = min(int(horizon), self.max_estimate)
        self.rng = rng
        self.window = WindowMax(window, initial=self.d)

    def next(self) -> tuple[int, int]:
        d = self.d
        if self.kind == "fixed":
            return d, d
        if self.kind == "noisy":
            est = d + int(self.rng.integers(-1, 2))
            return d, int(np.clip(est, 0, self.max_estimate))
        if self.kind == "spiky":
            return d, (self.max_estimate if self.rng.random() < SPIKE_PROB else d)
        true = int(np.clip(d + int(self.rng.integers(-1, 2)), 0, self.max_true))
        est = min(self.window.estimate(), self.max_estimate)
        self.window.observe(true)
        return true, est
