"""Why a reply was slow: the collector, the computation and the scheduler, told apart.

A served model's process holds a large heap (torch, the policy, gRPC: about 445 000 objects
for the flow policies here); one full collection of it took 265 ms on the 2-core machine,
13 control ticks at 50 Hz. ``freeze_heap`` (CPython's ``gc.freeze``, called once the model
is loaded) moves those objects out of every later scan, so the collections a control loop
meets touch only what its requests allocated (measured: docs/design.md, "Why a reply was slow").

``SlowCalls`` times each model call's wall clock, its thread's CPU time and the collector's
pauses inside it (``gc.callbacks``); a call far above the running median is counted, and
logged, with its cause: ``gc`` (a collection ran during it), ``cpu`` (the thread was on
its CPU longer: the call computed longer -- or, in a virtual machine, the host took the
virtual CPU away, which the guest counts as its thread's time) or ``sched`` (neither: the
thread waited for the CPU -- the machine's other work). The robot's late replies are then
traceable to one of them.
"""

from __future__ import annotations

import gc
import statistics
import time
from collections import deque

__all__ = ["freeze_heap", "GcPauses", "SlowCalls"]


def freeze_heap() -> int:
    """Collect once, then move every surviving object into the permanent generation
    (``gc.freeze``): later collections never scan them. Returns how many were frozen."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


class GcPauses:
    """The collector's pauses, process-wide, from the moment ``install`` is called: ``total_s``
    (their sum: a collection holds the interpreter, so it stalls a model call in any thread),
    ``count`` and ``longest_s``."""

    def __init__(self):
        self.total_s = 0.0
        self.count = 0
        self.longest_s = 0.0
        self._start = None

    def _callback(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._start = time.perf_counter()
        elif self._start is not None:
            took = time.perf_counter() - self._start
            self._start = None
            self.total_s += took
            self.count += 1
            self.longest_s = max(self.longest_s, took)

    def reset(self) -> None:
        """Forget what was timed so far (the start-up's own collections)."""
        self.total_s, self.count, self.longest_s = 0.0, 0, 0.0

    def install(self) -> "GcPauses":
        gc.callbacks.append(self._callback)
        return self

    def remove(self) -> None:
        if self._callback in gc.callbacks:
            gc.callbacks.remove(self._callback)


class SlowCalls:
    """Counts the calls whose wall time exceeds ``max(factor x median, median + extra_s)`` of
    the last ``window`` calls (none before ``warmup`` calls), each with its cause, and logs the
    first ``log_first`` of them."""

    CAUSES = ("gc", "cpu", "sched")

    def __init__(self, log=None, *, window: int = 200, warmup: int = 20, factor: float = 2.0,
                 extra_s: float = 0.010, log_first: int = 5):
        if window < 1 or warmup < 1 or factor < 1.0 or extra_s < 0:
            raise ValueError(f"SlowCalls: window {window} and warmup {warmup} >= 1, factor {factor} >= 1, "
                             f"extra_s {extra_s} >= 0")
        self.log = log
        self.window = deque(maxlen=int(window))
        self.warmup, self.factor, self.extra_s, self.log_first = int(warmup), float(factor), float(extra_s), log_first
        self.counts = {c: 0 for c in self.CAUSES}
        self.calls = 0

    @property
    def slow(self) -> int:
        return sum(self.counts.values())

    def record(self, wall_s: float, cpu_s: float, gc_s: float = 0.0, what: str = "a call") -> str | None:
        """Add one call; returns its cause when it was slow, else None."""
        self.calls += 1
        cause = None
        if len(self.window) >= self.warmup:
            med = statistics.median(self.window)
            if wall_s > max(self.factor * med, med + self.extra_s):
                excess = wall_s - med
                if gc_s >= 0.5 * excess:
                    cause = "gc"
                elif cpu_s - med >= 0.5 * excess:
                    cause = "cpu"
                else:
                    cause = "sched"
                self.counts[cause] += 1
                if self.log is not None and self.slow <= self.log_first:
                    self.log(f"slow inference ({cause}): {what} took {1000 * wall_s:.1f} ms against a median of "
                             f"{1000 * med:.1f} ms (thread CPU {1000 * cpu_s:.1f} ms, collector {1000 * gc_s:.1f} ms)"
                             + ("; further slow calls are counted, not logged" if self.slow == self.log_first else ""))
        self.window.append(wall_s)
        return cause

    def summary(self) -> str:
        return (f"{self.slow} slow inferences of {self.calls} (" +
                ", ".join(f"{c} {n}" for c, n in self.counts.items()) + ")")
