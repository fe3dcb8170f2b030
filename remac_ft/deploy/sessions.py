"""The session table of ``remac-ft serve``: who holds a slot, for how long, which ticks count.

Why its own piece: a robot server must not let a dead client or one bad request lock
robots out. The policy (documented in docs/design.md and the proto):

* **Slots**: at most ``max_sessions`` sessions. A session is *live* while it shows
  traffic -- an accepted Predict or a Keepalive -- at least every ``idle_s`` seconds
  (default 5 s; the robot client pings every idle_s / 4 from its own thread, so a robot
  that is holding, paused or between queries keeps its slot). Idle sessions are closed on
  *every* call (not only at handshake), so a robot that crashed without Bye frees its slot
  within ``idle_s`` and a new robot's handshake gets it. gRPC Python does not tell a server
  that a unary caller's connection went away, hence the timeout rather than a callback.
  Nothing lets one token holder keep a slot without sending traffic.
* **Ticks**: a request's tick must be in [0, 2^53] and at most ``max_tick_step`` beyond the
  session's newest (default 100000: over half an hour at 50 Hz). A tick older than the
  newest is answered ``superseded`` (a retried query's first call can arrive late), unless
  the newest chains onto it (a pipelined robot waits for both); it is not an error. The
  newest tick and the idle clock change only when a request has passed every check
  (``admit`` refuses, ``commit`` records), so a refused request changes nothing.
"""

from __future__ import annotations

import threading
import time
import uuid
from dataclasses import dataclass, field

import torch

from remac_ft.deploy.wire import WireError
from remac_ft.execution.chain import PlanChain

DEFAULT_IDLE_S = 5.0
DEFAULT_MAX_TICK_STEP = 100_000
MAX_TICK = 2 ** 53


class Busy(RuntimeError):
    """Every slot is held by a live session."""


@dataclass
class Session:
    generator: torch.Generator
    client: str = ""
    min_horizon: int = 1
    latest_tick: int = -1
    last_seen: float = field(default_factory=time.monotonic)
    served: int = 0
    refused_chunks: int = 0
    # pipelined robots: the chunks sent (chained prefixes, execution.chain) and the newest
    # request's chain tick (a query it chains onto is never answered superseded)
    plan: PlanChain = field(default_factory=PlanChain)
    latest_chain: int = 0


class SessionTable:
    def __init__(self, max_sessions: int = 4, idle_s: float = DEFAULT_IDLE_S,
                 max_tick_step: int = DEFAULT_MAX_TICK_STEP, log=None):
        if int(max_sessions) < 1:
            raise ValueError(f"max_sessions={max_sessions} must be >= 1")
        if not float(idle_s) > 0:
            raise ValueError(f"session_idle_s={idle_s} must be > 0 seconds")
        if int(max_tick_step) < 1:
            raise ValueError(f"max_tick_step={max_tick_step} must be >= 1")
        self.max_sessions, self.idle_s, self.max_tick_step = int(max_sessions), float(idle_s), int(max_tick_step)
        self.sessions: dict[str, Session] = {}
        self.lock = threading.Lock()
        self.log = log or (lambda msg: None)
        self.expired = 0

    def _expire(self) -> None:  # under the lock
        now = time.monotonic()
        for sid in [s for s, v in self.sessions.items() if now - v.last_seen > self.idle_s]:
            s = self.sessions.pop(sid)
            self.expired += 1
            self.log(f"session {sid[:8]} of {s.client} closed: no traffic for {self.idle_s:g} s "
                     f"(after {s.served} chunks)")

    def open(self, session: Session) -> str:
        with self.lock:
            self._expire()
            if len(self.sessions) >= self.max_sessions:
                raise Busy(f"server busy: {len(self.sessions)} robots connected (max_sessions={self.max_sessions}); "
                           "stop one or start the server with a larger max_sessions= (a robot that vanished "
                           f"without Bye frees its slot after {self.idle_s:g} s)")
            sid = uuid.uuid4().hex
            self.sessions[sid] = session
            return sid

    def get(self, sid: str) -> Session | None:
        """The live session ``sid`` (closing idle ones first), not touched."""
        with self.lock:
            self._expire()
            return self.sessions.get(sid)

    def touch(self, sid: str) -> Session | None:
        """A keepalive: the session's idle clock restarts."""
        with self.lock:
            self._expire()
            s = self.sessions.get(sid)
            if s is not None:
                s.last_seen = time.monotonic()
            return s

    def close(self, sid: str) -> Session | None:
        with self.lock:
            return self.sessions.pop(sid, None)

    def admit(self, session: Session, tick: int) -> None:
        """Refuse a tick no request of ``session`` may carry (changes nothing)."""
        if not 0 <= tick <= MAX_TICK:
            raise WireError(f"tick: {tick}, must be in [0, 2^53]")
        if session.latest_tick >= 0 and tick > session.latest_tick + self.max_tick_step:
            raise WireError(f"tick: {tick} is more than max_tick_step={self.max_tick_step} beyond the session's "
                            f"newest ({session.latest_tick}); a new run of ticks needs a new session (handshake)")

    def commit(self, session: Session, tick: int, chain: int = 0) -> None:
        """Record an accepted request: the newest tick (and its chain tick) and the idle clock."""
        with self.lock:
            if int(tick) >= session.latest_tick:
                session.latest_tick, session.latest_chain = int(tick), int(chain)
            session.last_seen = time.monotonic()

    @staticmethod
    def superseded(session: Session, tick: int) -> bool:
        """A newer observation of the robot is waiting and does not chain onto this query."""
        return session.latest_tick > tick and not 0 < session.latest_chain <= tick
