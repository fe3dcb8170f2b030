"""Recorded delay traces: what ``remac-ft robot`` measured, read back for ``eval delay_model=replay``.

A trace file is the results JSON ``remac-ft robot out=FILE`` writes: per episode its seed,
the estimator's settings and prior, and ``trace``, one record per chunk used (query tick,
tick used, measured delay in ticks, splice entry, estimate, compute time; the first record
is the first chunk, computed before the clock). Replaying gives the simulated executor the
same sequence of measured delays, query by query, episode by episode (matched by seed,
else by position), and the same estimator, so that the simulator and the robot differ only
in what the sequence cannot carry (sub-tick timing, the server).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


class TraceError(ValueError):
    """A trace file that cannot be replayed (the message names the problem and the fix)."""


@dataclass
class TraceEpisode:
    seed: int | None
    delays: list[int]  # the measured delay of each query after the first chunk, in order
    prior: int = 0  # the estimate before any delay was measured (the first chunk's latency in ticks)
    carried: dict | None = None  # the estimator's state carried in from the robot's earlier episodes

    def delay(self, k: int) -> int:
        """Query k's delay (k = 0: the first query after the first chunk); a replay longer than
        the recording starts the episode's sequence again."""
        return self.delays[k % len(self.delays)]


@dataclass
class Trace:
    path: str
    episodes: list[TraceEpisode]
    estimator: dict = field(default_factory=dict)  # window, quantile, cold_start, adaptive, h

    def for_episode(self, seed: int, index: int) -> TraceEpisode:
        by_seed = {e.seed: e for e in self.episodes if e.seed is not None}
        return by_seed.get(int(seed), self.episodes[index % len(self.episodes)])

    @property
    def delays(self) -> list[int]:
        return [d for e in self.episodes for d in e.delays]

    @property
    def median_delay(self) -> int:
        return int(np.median(self.delays))


def _valid_carried(state) -> bool:
    """A carried estimator state (``DelayEstimator.state()``) that ``load`` can take."""
    if not isinstance(state, dict):
        return False
    lists = [state.get(k, []) for k in ("history", "recent")]
    try:
        return (all(isinstance(v, list) for v in lists) and all(int(d) >= 0 for v in lists for d in v)
                and int(state.get("seen", 0)) >= 0 and (state.get("latest") is None or int(state["latest"]) >= 0))
    except (TypeError, ValueError):
        return False


def load_trace(path) -> Trace:
    p = Path(path)
    how = "record one with `remac-ft robot server=HOST:PORT out=FILE.json`"
    if not p.is_file():
        raise TraceError(f"trace={path}: no such file ({how})")
    try:
        data = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as ex:
        raise TraceError(f"trace={path} is not JSON ({ex}); {how}") from None
    eps = data.get("episodes") if isinstance(data, dict) else None
    if not eps:
        raise TraceError(f"trace={path} has no episodes; {how}")
    out, est = [], {}
    for i, ep in enumerate(eps):
        rec = ep.get("trace") if isinstance(ep, dict) else None
        if not isinstance(rec, list) or len(rec) < 2:
            raise TraceError(f"trace={path}: episode {i} has no per-query 'trace' with at least one query after the "
                             f"first chunk (written by an older `remac-ft robot`?); {how}")
        try:
            delays = [int(q["delay"]) for q in rec[1:]]
        except (KeyError, TypeError, ValueError):
            raise TraceError(f"trace={path}: episode {i} has a query record without an integer 'delay'") from None
        if min(delays) < 0:
            raise TraceError(f"trace={path}: episode {i} has a negative delay {min(delays)}")
        e = ep.get("estimator") or {}
        est = est or e
        seed = ep.get("seed")
        carried = e.get("carried")
        if carried is not None and not _valid_carried(carried):
            raise TraceError(f"trace={path}: episode {i}'s estimator 'carried' state is not lists of "
                             f"non-negative integer delays under 'history' and 'recent' (and integer 'seen', "
                             f"'latest'); {how}")
        inflight = e.get("inflight", 1)
        if isinstance(inflight, bool) or not isinstance(inflight, int) or inflight < 1:
            raise TraceError(f"trace={path}: episode {i}'s estimator 'inflight' is {inflight!r}, not a number of "
                             f"queries >= 1; {how}")
        within = e.get("within")
        if within is not None and (isinstance(within, bool) or not isinstance(within, int) or within < 0):
            raise TraceError(f"trace={path}: episode {i}'s estimator 'within' is {within!r}, not a delay >= 0 "
                             f"(the trained q_max pipelining stops at); {how}")
        out.append(TraceEpisode(None if seed is None else int(seed), delays, int(e.get("prior", delays[0])),
                                carried))
    return Trace(str(p), out, dict(est))
