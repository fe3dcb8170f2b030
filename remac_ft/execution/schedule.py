"""The robot's chunk queue, tick by tick: what to execute, when to query, where to splice.

One state machine, with no clock and no transport in it, so that the wall-clock loop (the
in-process ``RealtimeRunner`` and the networked ``RobotClient``, both through
``execution.realtime.run_ticks``) and the simulator replaying a recorded delay trace
(``execution.executor.run_episodes(trace=...)``) follow the same rules:

* **Execute.** Tick t executes entry t - offset of the current chunk (offset = the tick its
  entry 0 is for). Past its last entry the chunk has run out: the last action is held and
  the tick is counted ``starved`` (the fallback, never the plan).
* **Query.** A query carries the prefix (the chunk's remaining entries, padded to P rows
  with the last real action: what the robot will actually command while it waits), its
  real length, and the delay estimate under the consumption bound
  (``DelayEstimator.bounded``): never more than the remaining entries.
* **Splice.** A reply for the query at tick q used first at tick t has the measured delay
  d = t - q (what the estimator learns). It is spliced at entry min(d, n), n = the actions
  the robot actually executed since the observation (the executing chunk's entries up to
  tick t from tick q; one query in flight: the prefix's real length). While the
  robot did not starve that is d (time-aligned, RTC's protocol); when it ran out it held,
  and the new chunk continues from the entry after the last one it executed. A reply for
  a query older than the executing chunk is *late* (discarded).
* **Schedule (never run out).** After a splice the next query is due at
  offset + h_eff, h_eff = clip(P - d_up - margin, 1, h), d_up = ``DelayEstimator.upper()``
  after the splice (the max of the recent delays), margin = 1 tick by default (a delay one
  tick above the recent max is the commonest surprise): its reply is then due before tick
  offset + P, when the chunk runs out. Under a fixed delay d <= P - h - margin this is the
  protocol's every-h schedule (margin=0: for every d <= P - h).
  With one query in flight (``inflight=1``) the next query cannot go out before the reply
  to the last one, at entry d_k, so its reply is used by entry max(d_k, h_eff) + d_{k+1}.
  Hence: with h <= P / 2, no trace whose delays stay <= P / 2 ever starves, whatever the
  estimates; with a longer h, the shortening keeps it so while the recent max + margin
  bounds the next delay. Consecutive delays with d_k + d_{k+1} > P cannot be kept fed by
  one query in flight: the robot holds and the ticks are counted. ``adaptive=False`` keeps
  the fixed every-h schedule (the old behaviour).
* **Pipelined (``inflight`` = n > 1).** A query goes out every h_eff ticks after the last
  one *sent*, with up to n unanswered. Its prefix is the robot's rows and it names the
  oldest unanswered query (``Query.chain``): the policy side replaces the rows the pending
  chunks will replace (``execution.chain.PlanChain``). Its consumption bound and horizon
  count from the newest pending query (whose chunk the robot will be executing). The
  reply to query k+1 is then used by entry h_eff + d_{k+1} of chunk k, whatever d_k was:
  no starving while d_{k+1} <= P - h_eff (the recent max + margin bounds it) and n >=
  ceil(d / h_eff) queries may be in flight. It needs a policy side that answers queries in
  order faster than one per h_eff ticks (compute < h_eff ticks); the delay it removes is
  the transport's (network, queueing), not a model slower than the query rate.
* **Pipelined within the trained delays (``within`` = q_max).** A prefix-held finetune
  continues a held prefix of at most its trained q_max rows. Past that a pipelined query
  asks it to continue from row d > q_max, where one query in flight holds instead and
  splices at the consumption point (the continuation stays inside the trained range).
  So with ``within`` set, queries are pipelined only while the delay estimate e <= within
  (past it, one in flight and its schedule), spaced h_eff = clip(P - d_up, 1, h) without
  the margin: these policies lose where the interval shortens (the official preset 0.62 ->
  0.24 at h_eff 3 instead of 4 on P = 8; 0.08-0.13 with its overlap held, ``eval.min_delay``),
  and a late reply is what the second query in flight is for. A delay above the recent max can still run the chunk out (counted).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from remac_ft.execution.estimate import DelayEstimator


@dataclass
class Query:
    tick: int
    prefix: np.ndarray | None  # (P, A) raw units; None once the chunk has run out
    prefix_len: int  # real rows of the prefix (the chunk's remaining entries), >= 0
    estimate: int  # the delay the policy is told (consumption-bounded)
    estimate_raw: int  # the estimator's value before the bound
    horizon: int  # the strategy's horizon argument: it holds at most P - horizon prefix rows
    retry: bool = False  # sent while an earlier query was still unanswered
    chain: int = 0  # pipelined: the tick of the oldest unanswered query (its rows are the policy side's)


def held_prefix(chunk: np.ndarray, s: int) -> tuple[np.ndarray | None, int]:
    """The prefix of a query sent s entries into the executing ``chunk``: its P - s remaining
    actions, padded to (P, A) with the last real action (the action the robot holds if the
    chunk runs out), and that real length (``None`` and <= 0 when the chunk has run out)."""
    plen = len(chunk) - s
    if plen <= 0:
        return None, plen
    prefix = np.empty_like(chunk)
    prefix[:plen] = chunk[s:]
    prefix[plen:] = chunk[-1]
    return prefix, plen


class ChunkQueue:
    def __init__(self, chunk_size: int, horizon: int, estimator: DelayEstimator | None = None, *,
                 adaptive: bool = True, margin: int = 1, inflight: int = 1, within: int | None = None):
        if not 1 <= int(horizon) <= int(chunk_size):
            raise ValueError(f"horizon must be in [1, P={chunk_size}], got {horizon}")
        self.p, self.h = int(chunk_size), int(horizon)
        self.estimator = estimator if estimator is not None else DelayEstimator()
        self.adaptive, self.margin = bool(adaptive), int(margin)
        if self.margin < 0:
            raise ValueError(f"margin must be >= 0 ticks, got {margin}")
        self.inflight = int(inflight)
        if not 1 <= self.inflight <= self.p:
            raise ValueError(f"inflight must be in [1, P={self.p}] queries, got {inflight}")
        if within is not None and not 0 <= int(within) < self.p:
            raise ValueError(f"within (the policy's trained q_max) must be in [0, P={self.p}), got {within}")
        self.within = None if within is None else int(within)
        self.in_flight: dict[int, Query] = {}
        self.cur: np.ndarray | None = None
        self.cur_tick = self.offset = self.cur_id = 0
        self.next_query = 0
        self.last: np.ndarray | None = None
        self.starved = self.underestimates = 0
        self.starved_ticks: list[int] = []

    # ------------------------------------------------------------------ state
    def start(self, chunk: np.ndarray, prior: int | None = None) -> None:
        """The episode's first chunk, for tick 0 (computed before the clock runs); ``prior``
        is the estimate used before any delay was measured (the first chunk's latency in ticks)."""
        if prior is not None:
            self.estimator.prior = int(prior)
        self.cur, self.cur_tick, self.offset, self.cur_id = np.asarray(chunk), 0, 0, 0
        self.last = self.cur[0]
        self.next_query = self.effective_horizon()

    def effective_horizon(self) -> int:
        if not self.adaptive:
            return self.h
        if self._pipelined_within():  # no margin: the second query in flight is the margin (module docstring)
            return int(np.clip(self.p - self.estimator.upper(), 1, self.h))
        return int(np.clip(self.p - self.estimator.upper() - self.margin, 1, self.h))

    @property
    def pending(self) -> int:
        return len(self.in_flight)

    def scheduled(self, t: int) -> bool:
        """Whether a query is due at tick t on the schedule (the transport decides whether
        one may go out while another is unanswered)."""
        return t >= self.next_query

    @property
    def can_pipeline(self) -> bool:
        """Whether another query may go out on schedule while some are unanswered."""
        if self.within is not None and not self._pipelined_within():
            return self.pending < 1  # past the trained delays: one in flight, its schedule
        return self.pending < self.inflight

    def _pipelined_within(self) -> bool:
        return self.within is not None and self.estimator.estimate() <= self.within

    # ------------------------------------------------------------------ the three events
    def query(self, t: int) -> Query:
        s = t - self.offset
        prefix, plen = held_prefix(self.cur, s)
        raw = self.estimator.estimate()
        if prefix is None:
            q = Query(t, None, 0, 0, raw, self.p, bool(self.in_flight))
        else:
            chain = min(self.in_flight) if self.in_flight and self.inflight > 1 else 0
            if chain:  # the plan continues with the newest pending chunk (entry 0 at its tick)
                newest = max(self.in_flight)
                plen, s = newest + self.p - t, t - newest
            horizon = min(max(s, 1), self.p)
            est = min(self.estimator.bounded(plen), self.p - horizon)
            q = Query(t, prefix, plen, est, raw, horizon, bool(self.in_flight), chain)
        self.in_flight[t] = q
        if self.inflight > 1:
            self.next_query = t + self.effective_horizon()
        return q

    def drop(self, q_tick: int) -> None:
        """A query that will not be answered (failed, superseded)."""
        self.in_flight.pop(int(q_tick), None)

    def arrive(self, t: int, q_tick: int, chunk: np.ndarray) -> dict | None:
        """Splice the reply to the query at ``q_tick`` in at tick t; returns its record, or
        None for a late reply (discarded)."""
        q = self.in_flight.pop(int(q_tick), None)
        if q is None or q_tick <= self.cur_tick:
            return None
        d = int(t - q_tick)
        entry = min(d, max(self.offset + self.p - int(q_tick), 0))  # the entries executed since q_tick
        self.cur, self.cur_tick, self.offset, self.cur_id = np.asarray(chunk), int(q_tick), t - entry, self.cur_id + 1
        for k in [k for k in self.in_flight if k < q_tick]:  # older questions are moot now
            del self.in_flight[k]
        self.estimator.observe(d)
        under = d > q.estimate_raw
        self.underestimates += under
        if self.inflight > 1 and self.in_flight:  # newer queries pending: the schedule follows the newest
            self.next_query = max(self.in_flight) + self.effective_horizon()
        else:
            self.next_query = self.offset + self.effective_horizon()
        rec = {"tick": int(q_tick), "used": int(t), "delay": d, "entry": int(entry), "estimate": q.estimate,
               "estimate_raw": q.estimate_raw, "prefix_len": q.prefix_len, "underestimate": bool(under)}
        if q.chain:
            rec["chain"] = int(q.chain)
        return rec

    def action(self, t: int) -> tuple[np.ndarray, int, bool]:
        """(the action for tick t, the chunk it comes from, starved)."""
        j = t - self.offset
        starved = j >= self.p
        if starved:
            self.starved += 1
            self.starved_ticks.append(int(t))
        else:
            self.last = self.cur[j]
        return self.last, self.cur_id, starved
