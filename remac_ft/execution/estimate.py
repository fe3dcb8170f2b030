"""The delay estimate a robot sends with each query: one rule for every loop that measures delays.

A robot only learns a query's delay (ticks from the observation to the tick its chunk is
first used) after the fact; the next query must guess it. RTC's rule, the maximum of the
last few measured delays, never forgets a slow first query (a cold start: JIT, caches,
the first gRPC call) while it is in the window, and under-estimates as soon as the delay
drifts above what the window saw. ``DelayEstimator`` is:

* a high quantile (default p95) of the last ``window`` measured delays, the empirical one
  (``method="inverted_cdf"``: the smallest measured delay that at least that fraction of
  the window does not exceed; a measured value, never an interpolated one; with 20 delays,
  p95 is the second largest, so one spike in 20 does not set the estimate),
* with the first ``cold_start`` measurements kept out of the window (they only stand in as
  the estimate until a real one exists), and the ``prior`` (the first chunk's latency in
  ticks, say) used before anything was measured at all;
* ``upper()`` is the conservative value the *schedule* uses (the max of the last ``window``
  measurements, cold start included: querying early costs a policy call, querying late
  starves the robot);
* ``bounded(remaining)`` applies the consumption bound: a query is never told a delay
  longer than the actions the robot can actually execute from its prefix before the reply
  (the chunk's remaining entries), since rows past them are never executed from the prefix.

``WindowMax`` (RTC's rule, the evaluation's ``window_max`` delay model) is the special case
quantile = 1, no cold start. The real-time runner, the robot client and the replaying
simulator use this one class (through ``execution.schedule.ChunkQueue``).
"""

from __future__ import annotations

from collections import deque

import numpy as np


class DelayEstimator:
    """``estimate()`` before a query, ``observe(d)`` once its delay is measured."""

    def __init__(self, window: int = 20, quantile: float = 0.95, cold_start: int = 1, prior: int = 0):
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        if not 0.0 < quantile <= 1.0:
            raise ValueError(f"quantile must be in (0, 1], got {quantile}")
        if cold_start < 0:
            raise ValueError(f"cold_start must be >= 0, got {cold_start}")
        self.window, self.quantile, self.cold_start = int(window), float(quantile), int(cold_start)
        self.prior = int(prior)
        self.history: deque[int] = deque(maxlen=self.window)
        self.recent: deque[int] = deque(maxlen=self.window)  # cold start included (for upper())
        self.seen = 0  # measurements so far, cold start included
        self.latest: int | None = None

    def settings(self) -> dict:
        return {"window": self.window, "quantile": self.quantile, "cold_start": self.cold_start}

    def estimate(self) -> int:
        if self.history:
            return int(np.quantile(np.fromiter(self.history, dtype=np.int64), self.quantile, method="inverted_cdf"))
        return self.prior if self.latest is None else self.latest

    def observe(self, measured: int) -> None:
        measured = int(measured)
        if measured < 0:
            raise ValueError(f"a measured delay cannot be negative, got {measured}")
        self.seen += 1
        self.latest = measured
        self.recent.append(measured)
        if self.seen > self.cold_start:
            self.history.append(measured)

    def upper(self) -> int:
        """A conservative delay for scheduling: max(estimate, the last ``window`` measurements)."""
        return max(self.estimate(), max(self.recent) if self.recent else self.prior)

    def bounded(self, remaining: int) -> int:
        """The estimate under the consumption bound: at most ``remaining`` actions."""
        return max(0, min(self.estimate(), int(remaining)))


class WindowMax(DelayEstimator):
    """Delay estimate = max of the last ``window`` measured delays (RTC's real-robot rule)."""

    def __init__(self, window: int = 5, initial: int = 0):
        super().__init__(window, quantile=1.0, cold_start=0, prior=initial)

    @property
    def initial(self) -> int:
        return self.prior
