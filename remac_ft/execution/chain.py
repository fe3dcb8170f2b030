"""Chained queries: the prefix of a query sent while earlier ones are still unanswered.

Why: with one query in flight the next cannot go out before the last reply arrives, so a
chunk of P actions is only kept fed while two consecutive delays sum to at most P
(``execution.schedule``). A second query in flight removes that limit, but its prefix (the
actions the robot will execute while it waits) then includes rows of a chunk the robot
has not received yet. The policy side has: it computed that chunk. So the robot sends its
own rows and names the oldest query it is still waiting for (``chain``); the policy side
(the server's session, the in-process runner's thread, the simulator replaying a trace)
keeps the chunks it answered and rewrites the rows the pending chunks will replace.

Which rows: the robot switches to the reply of the query at tick q when it arrives, at
entry d (the measured delay). The policy was told the estimate e for that query and held
the prefix's first e rows, so entries < e of the new chunk are the rows the robot had
planned anyway; from tick q + e on the robot executes the new chunk's rows whatever the
arrival tick within [q, q + e]. So row i of a chained prefix (tick t + i) is the robot's
own row before the first pending switch and, from tick q + e of each answered pending
query (oldest first), entry t + i - q of its chunk; past that chunk's last entry, its last
action (what the robot holds if it runs out). A pending query the policy side never
answered (superseded, lost) is skipped: its rows stay those of the chunk before it.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class PlanChain:
    """The chunks one robot was answered, newest last, for rewriting chained prefixes."""

    def __init__(self, keep: int = 8):
        self.answered: deque[tuple[int, int, np.ndarray]] = deque(maxlen=int(keep))

    def record(self, tick: int, estimate: int, chunk: np.ndarray) -> None:
        """The reply to the query at ``tick`` (told the delay ``estimate``) was ``chunk``."""
        self.answered.append((int(tick), max(int(estimate), 0), np.asarray(chunk)))

    def prefix(self, tick: int, chain: int, prefix: np.ndarray | None) -> np.ndarray | None:
        """The prefix of the query at ``tick`` whose oldest unanswered query is at ``chain``
        (0: none, the robot's rows are the plan). ``prefix``: the robot's rows (P, A)."""
        if prefix is None or chain <= 0:
            return prefix
        pending = sorted((a for a in self.answered if chain <= a[0] < tick), key=lambda a: a[0])
        if not pending:
            return prefix
        out = np.array(prefix, copy=True)
        p = len(out)
        for q, e, chunk in pending:
            start = max(q + min(e, p), tick) - tick  # the first row this chunk replaces
            if start >= p:
                continue
            idx = np.minimum(np.arange(tick + start, tick + p) - q, len(chunk) - 1)
            out[start:] = chunk[idx]
        return out
