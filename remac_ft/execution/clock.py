"""The fixed-rate wall clock the real-time loops tick on.

``execution.realtime.RealtimeRunner`` (policy in a thread) and ``deploy.client.RobotClient``
(policy over gRPC) both run one action per control period on the same schedule: tick t is
due at ``start + t * dt``, measured from when the first chunk is in hand, and a chunk counts
as arrived for tick t when it is done by that *scheduled* time, not by when the loop woke.
One clock keeps the two loops' timing identical (the simulated and the networked delay
measurements are compared against each other), so it lives here rather than in each loop.
"""

from __future__ import annotations

import time


class TickClock:
    """``start()`` once, then ``wait(t)`` at the top of tick t."""

    def __init__(self, dt: float):
        self.dt = float(dt)
        self.start_s: float | None = None

    def start(self) -> float:
        """Tick 0 is now; returns that time (``time.perf_counter`` seconds)."""
        self.start_s = time.perf_counter()
        return self.start_s

    def due(self, t: int) -> float:
        """The scheduled time of tick t."""
        if self.start_s is None:
            raise RuntimeError("TickClock.due() before start()")
        return self.start_s + t * self.dt

    def wait(self, t: int) -> tuple[float, bool]:
        """Sleep until tick t is due. Returns (its scheduled time, overrun), overrun being
        True when the loop reaches the tick more than one period late."""
        tick_time = self.due(t)
        lag = tick_time - time.perf_counter()
        if lag > 0:
            time.sleep(lag)
            return tick_time, False
        return tick_time, -lag > self.dt
