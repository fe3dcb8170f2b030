"""The delay estimate a robot sends with each query: one rule for every loop that measures delays.

A robot only learns a query's delay (ticks from the observation to the tick its chunk is
first used) after the fact; the next query must guess it. RTC's rule, the maximum of the
last few measured delays, never forgets a slow first query (a cold start: JIT, caches,
the first gRPC call) while it is in the window, and under-estimates as soon as the delay
drifts above what the window saw. ``DelayEstimator`` is:

* a high quantile (default p95) of the last ``window`` (default 40) measured delays, as a
  *prediction* bound (``rank="predictive"``, the default): of n measured delays, the
  ceil(q (n + 1))-th smallest. For delays that are exchangeable (no drift) the next one
  exceeds it with probability at most 1 - q, whatever their distribution (the rank of a new
  draw among n + 1 is uniform); the window's empirical quantile (``rank="empirical"``,
  ``np.quantile(method="inverted_cdf")``, the rule before) is exceeded more often than that:
  with 20 delays its p95 is the second largest, exceeded by the next delay with probability
  2 / 21 = 9.5 % (fewer with ties), which is what the real path measured (up to 5.6 % of
  queries, issue 29). With 40 delays the predictive p95 is the second largest (39 / 41 =
  95.1 % covered), so one spike in 40 does not set the estimate; while fewer than 19 are
  measured it is their maximum. Always a measured value, never an interpolated one;
* with the first ``cold_start`` measurements kept out of the window (they only stand in as
  the estimate until a real one exists), and the ``prior`` (the first chunk's latency in
  ticks, say) used before anything was measured at all;
* carried from one episode to the next by the robot (``state()`` / ``load()``; the robot
  client's and the real-time runner's ``carry=True``, the default): the delays to one server
  do not change at an episode's reset, and a fresh window spends each episode's first ~20
  queries on the maximum of a few delays, where most underestimates were (RTC on the
  transfer cube at 150 ms: 9 % of the first 19 queries of an episode, 2 % after). The trace
  records the carried state, so the replay starts each episode from it too;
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

import math
from collections import deque

import numpy as np


class DelayEstimator:
    """``estimate()`` before a query, ``observe(d)`` once its delay is measured."""

    RANKS = ("predictive", "empirical")

    def __init__(self, window: int = 40, quantile: float = 0.95, cold_start: int = 1, prior: int = 0,
                 rank: str = "predictive"):
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        if not 0.0 < quantile <= 1.0:
            raise ValueError(f"quantile must be in (0, 1], got {quantile}")
        if cold_start < 0:
            raise ValueError(f"cold_start must be >= 0, got {cold_start}")
        if rank not in self.RANKS:
            raise ValueError(f"rank must be one of {', '.join(self.RANKS)}, got {rank!r}")
        self.rank = rank
        self.window, self.quantile, self.cold_start = int(window), float(quantile), int(cold_start)
        self.prior = int(prior)
        self.history: deque[int] = deque(maxlen=self.window)
        self.recent: deque[int] = deque(maxlen=self.window)  # cold start included (for upper())
        self.seen = 0  # measurements so far, cold start included
        self.latest: int | None = None

    def settings(self) -> dict:
        return {"window": self.window, "quantile": self.quantile, "cold_start": self.cold_start, "rank": self.rank}

    def estimate(self) -> int:
        if self.history:
            seen = np.fromiter(self.history, dtype=np.int64)
            if self.rank == "empirical":
                return int(np.quantile(seen, self.quantile, method="inverted_cdf"))
            n = len(seen)
            k = min(n, math.ceil(self.quantile * (n + 1) - 1e-9))  # 1-based rank; the max when q (n + 1) > n
            return int(np.partition(seen, k - 1)[k - 1])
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

    def state(self) -> dict:
        """What it has measured (JSON-ready): ``load`` gives a fresh estimator the same state."""
        return {"history": list(self.history), "recent": list(self.recent), "seen": self.seen, "latest": self.latest}

    def load(self, state: dict) -> "DelayEstimator":
        """Continue from ``state`` (another estimator's, or a trace's record of one): the next
        episode of one robot keeps the delays it measured, since the round trip to its server
        did not change at the reset."""
        self.history.clear()
        self.recent.clear()
        self.history.extend(int(v) for v in state.get("history", ()))
        self.recent.extend(int(v) for v in state.get("recent", ()))
        self.seen = int(state.get("seen", 0))
        latest = state.get("latest")
        self.latest = None if latest is None else int(latest)
        return self

    @classmethod
    def recorded(cls, settings: dict, carried: dict | None = None) -> "DelayEstimator":
        """The estimator a recorded robot ran, from its trace's settings (a trace recorded before
        the predictive rank has no ``rank``: the window's empirical quantile) and the state it
        carried in from earlier episodes, if any."""
        kw = {k: settings[k] for k in ("window", "quantile", "cold_start") if k in settings}
        est = cls(**kw, rank=settings.get("rank", "empirical"))
        return est.load(carried) if carried else est

    def upper(self) -> int:
        """A conservative delay for scheduling: max(estimate, the last ``window`` measurements)."""
        return max(self.estimate(), max(self.recent) if self.recent else self.prior)

    def bounded(self, remaining: int) -> int:
        """The estimate under the consumption bound: at most ``remaining`` actions."""
        return max(0, min(self.estimate(), int(remaining)))


class WindowMax(DelayEstimator):
    """Delay estimate = max of the last ``window`` measured delays (RTC's real-robot rule)."""

    def __init__(self, window: int = 5, initial: int = 0):
        super().__init__(window, quantile=1.0, cold_start=0, prior=initial, rank="empirical")

    @property
    def initial(self) -> int:
        return self.prior
