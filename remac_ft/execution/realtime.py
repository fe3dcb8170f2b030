"""Real-time execution: the policy on wall-clock time beside a fixed-rate control loop.

The simulated executor counts delays in steps; here they come from measured latency.
The control loop ticks every ``dt`` seconds (the task's 0.02 s) and sends one action per
tick; the policy runs in a background thread. Every h ticks (when no query is in flight)
the loop sends the current observation, the prefix (the current chunk's remaining
actions) and the delay estimate; the chunk is used from the first tick whose scheduled
time is at or after its completion, at entry (that tick - query tick). That count of
ticks served by the old chunk is the measured delay d; the estimate given to the next
query is the max of the last ``window`` measured delays (RTC's rule; the first chunk's
latency seeds the window). Note d here is the number of ticks the old chunk covered,
i.e. ceil(latency / dt) on a loop that is on schedule: the action for the query tick
itself must come from the old chunk.

``injected_latency`` (seconds) is added to every inference, to emulate a slower model or
a network hop (e.g. 0.075, 0.150). If a chunk runs out before the next arrives, the last
action is held and the tick is counted as ``starved``; ticks started late are ``overruns``.

A2C2 methods (a strategy with ``correct``) correct every tick's action in the control loop,
from an observation read that tick (one small MLP: a fraction of a millisecond, beside the
tick's 20 ms), not in the policy thread: the correction's point is the latest observation.

The robot side is an interface (``get_observation()``, ``send_action(a)``); ``SimRobot``
puts an ``AlohaEnv`` behind it (the sim steps once per tick, so it waits on the clock),
and a real robot loop plugs in the same way.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from remac_ft.envs.aloha import AlohaEnv, state_vector
from remac_ft.execution.clock import TickClock
from remac_ft.execution.delays import WindowMax
from remac_ft.execution.strategies import Strategy


class Robot(Protocol):
    def get_observation(self) -> dict:
        """``{"state": (S,) float, "images": (n_cam, H, W, 3) uint8 (pixel policies only)}``."""

    def send_action(self, action: np.ndarray) -> None:
        """Command one action (raw units); called once per control tick."""


class SimRobot:
    """An ``AlohaEnv`` episode behind the ``Robot`` interface."""

    def __init__(self, env: AlohaEnv, seed: int):
        self.env = env
        self.obs, _ = env.reset(seed)
        self.rewards: list[float] = []
        self.success = False

    def get_observation(self) -> dict:
        out = {"state": state_vector(self.obs, self.env.obs_mode)}
        if self.env.obs_mode == "pixels":
            out["images"] = np.stack([self.obs["images"][c] for c in self.env.cameras])
        return out

    def send_action(self, action) -> None:
        self.obs, reward, success, _, _ = self.env.step(action)
        self.rewards.append(reward)
        self.success |= success


@dataclass
class RealtimeLog:
    actions: list = field(default_factory=list)
    chunk_ids: list = field(default_factory=list)
    # per chunk: query tick, tick it was first used, measured delay (ticks), estimate given, latency (s)
    queries: list = field(default_factory=list)
    overruns: int = 0
    starved: int = 0

    @property
    def measured_delays(self) -> list[int]:
        return [q["delay"] for q in self.queries[1:]]


def held_prefix(chunk: np.ndarray, s: int) -> tuple[np.ndarray | None, int]:
    """The prefix a query sent s entries into the executing ``chunk`` carries: its P - s
    remaining actions, zero-padded to (P, A), and that length (``None`` and <= 0 when the
    chunk has run out)."""
    plen = len(chunk) - s
    if plen <= 0:
        return None, plen
    prefix = np.zeros_like(chunk)
    prefix[:plen] = chunk[s:]
    return prefix, plen


class RealtimeRunner:
    def __init__(self, robot: Robot, strategy: Strategy, horizon: int, *, dt: float = 0.02, window: int = 5,
                 injected_latency: float = 0.0, seed: int = 0, timeout_s: float = 60.0):
        if strategy.schedule != "async" or strategy.ensemble:
            raise ValueError(
                f"the real-time runner executes latest-chunk async strategies; {strategy.name!r} is not one")
        if not 1 <= horizon <= strategy.chunk_size:
            raise ValueError(f"horizon must be in [1, P={strategy.chunk_size}], got {horizon}")
        self.robot, self.strategy, self.h = robot, strategy, int(horizon)
        self.dt, self.injected, self.timeout = float(dt), float(injected_latency), float(timeout_s)
        self.window_size, self.seed = int(window), int(seed)
        self.window = WindowMax(self.window_size)

    def _infer(self, requests: queue.Queue, results: queue.Queue) -> None:
        while True:
            req = requests.get()
            if req is None:
                return
            tick, obs, prefix, est, horizon = req
            t0 = time.perf_counter()
            try:
                batch = {k: np.asarray(v)[None] for k, v in obs.items()}
                chunk = self.strategy.propose(batch, None if prefix is None else prefix[None],
                                              np.array([est]), horizon)[0]
                if self.injected > 0:
                    time.sleep(self.injected)
            except BaseException as ex:  # hand the failure to the control loop
                results.put(ex)
                continue
            done = time.perf_counter()
            results.put((tick, chunk, est, done - t0, done))

    def _get(self, results: queue.Queue):
        try:
            item = results.get(timeout=self.timeout)
        except queue.Empty:
            raise RuntimeError(f"the policy gave no chunk within {self.timeout} s") from None
        if isinstance(item, BaseException):
            raise RuntimeError(f"policy inference failed: {item!r}") from item
        return item

    def run(self, steps: int) -> RealtimeLog:
        p, h, dt = self.strategy.chunk_size, self.h, self.dt
        log = RealtimeLog()
        self.window = WindowMax(self.window_size)
        requests, results = queue.Queue(), queue.Queue()
        worker = threading.Thread(target=self._infer, args=(requests, results), daemon=True, name="policy")
        worker.start()
        self.strategy.reset(self.seed)
        try:
            requests.put((0, self.robot.get_observation(), None, 0, h))
            _, actions, _, latency, _ = self._get(results)
            self.window.observe(math.ceil(latency / dt))
            log.queries.append({"tick": 0, "used": 0, "delay": 0, "estimate": 0, "latency_s": latency})
            cur, cur_offset, cur_id = actions, 0, 0
            in_flight, ready, next_query, last = False, None, h, actions[0]
            correct = getattr(self.strategy, "correct", None)
            clock = TickClock(dt)
            clock.start()
            for t in range(int(steps)):
                tick_time, overrun = clock.wait(t)
                log.overruns += overrun
                if in_flight and ready is None:
                    try:
                        ready = results.get_nowait()
                    except queue.Empty:
                        pass
                    if isinstance(ready, BaseException):
                        raise RuntimeError(f"policy inference failed: {ready!r}") from ready
                if ready is not None and ready[4] <= tick_time:
                    q_tick, chunk, est, latency, _ = ready
                    d = t - q_tick
                    self.window.observe(d)
                    cur, cur_offset, cur_id = chunk, q_tick, cur_id + 1
                    log.queries.append({"tick": q_tick, "used": t, "delay": d, "estimate": est, "latency_s": latency})
                    in_flight, ready = False, None
                if not in_flight and t >= next_query:
                    s = t - cur_offset
                    prefix, plen = held_prefix(cur, s)
                    est = min(self.window.estimate(), max(plen, 0))
                    requests.put((t, self.robot.get_observation(), prefix, est, min(max(s, 1), p)))
                    in_flight, next_query = True, t + h
                j = t - cur_offset
                if j < p:
                    last = cur[j]
                    if correct is not None:  # A2C2: in the control loop, from this tick's observation
                        o = {k: np.asarray(v)[None] for k, v in self.robot.get_observation().items()}
                        last = correct(o, np.asarray(last)[None], np.array([j]))[0]
                else:
                    log.starved += 1
                self.robot.send_action(last)
                log.actions.append(np.array(last))
                log.chunk_ids.append(cur_id)
        finally:
            requests.put(None)
            worker.join(timeout=self.timeout)
        return log
