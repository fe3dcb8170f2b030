"""Real-time execution: the policy on wall-clock time beside a fixed-rate control loop.

The simulated executor counts delays in steps; here they come from measured latency.
``run_ticks`` is THE wall-clock loop, used by the in-process ``RealtimeRunner`` (policy in
a background thread) and by the networked ``deploy.client.RobotClient`` (policy over
gRPC): it ticks every ``dt`` seconds (``execution.clock.TickClock``), splices in the
replies its link says are usable by the tick's scheduled time, sends a query when
``execution.schedule.ChunkQueue`` says one is due and the link may send, and commands one
action. The queue holds every rule (prefix, delay estimate, splice entry, adaptive
schedule, starvation); a link is only a transport: ``poll(t, tick_time)`` -> usable replies
``(query tick, chunk, info)``, ``can_send(t, queue)``, ``send(query, obs)``,
``spliced(t, record)``.

A chunk counts as arrived for tick t when it is done by tick t's *scheduled* time; the
measured delay d is the number of ticks from the query to that tick (the action of the
query tick itself comes from the old chunk, so d = ceil(latency / dt) on a loop that keeps
its schedule). ``injected_latency`` (seconds) delays every reply's availability, to emulate
a network hop (e.g. 0.075, 0.150): the policy is free for the next query meanwhile, as a
server is. ``inflight`` (default "auto": ``AUTO_INFLIGHT`` by the method, ``AUTO_WITHIN`` for a finetune
whose trained q_max is known, else 1) is how many
queries may be unanswered at once; above 1
the schedule is pipelined and each query's prefix chained onto the pending chunks
(``execution.schedule``, ``execution.chain``). Ticks started more than a period late are
``overruns``; ticks on which the chunk had run out (last action held) are ``starved``.

A2C2 methods (a strategy with ``correct``; in ``remac-ft robot``, the client's head) correct
every tick's action in the control loop, from an observation read that tick (one small MLP:
a fraction of a millisecond, beside the tick's 20 ms), not in the policy thread: the
correction's point is the latest observation.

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
from remac_ft.execution.chain import PlanChain
from remac_ft.execution.clock import TickClock
from remac_ft.execution.estimate import DelayEstimator
from remac_ft.execution.schedule import ChunkQueue, Query
from remac_ft.execution.strategies import Strategy


class Robot(Protocol):
    def get_observation(self) -> dict:
        """``{"state": (S,) float, "images": (n_cam, H, W, 3) uint8 (pixel policies only)}``."""

    def send_action(self, action: np.ndarray) -> None:
        """Command one action (raw units); called once per control tick."""


class SimRobot:
    """An ``AlohaEnv`` episode behind the ``Robot`` interface. ``action_noise_std``: Gaussian
    noise on every executed action, drawn from the stream the simulated executor uses for
    the same seed (so a replay of this episode meets the same noise, tick for tick)."""

    def __init__(self, env: AlohaEnv, seed: int, action_noise_std: float = 0.0):
        from remac_ft.execution.executor import NOISE_STREAM

        self.env = env
        self.obs, _ = env.reset(seed)
        self.rewards: list[float] = []
        self.success = False
        self.noise_std = float(action_noise_std)
        self.noise = np.random.default_rng([int(seed), NOISE_STREAM])

    def get_observation(self) -> dict:
        out = {"state": state_vector(self.obs, self.env.obs_mode)}
        if self.env.obs_mode == "pixels":
            out["images"] = np.stack([self.obs["images"][c] for c in self.env.cameras])
        return out

    def send_action(self, action) -> None:
        if self.noise_std > 0:
            action = action + self.noise.normal(0.0, self.noise_std, size=np.shape(action))
        self.obs, reward, success, _, _ = self.env.step(action)
        self.rewards.append(reward)
        self.success |= success


@dataclass
class RealtimeLog:
    actions: list = field(default_factory=list)
    chunk_ids: list = field(default_factory=list)
    # per chunk used: query tick, tick first used, measured delay d (ticks), splice entry,
    # estimate sent, the estimator's value before the consumption bound, prefix length,
    # underestimate (d > that value), latency (s) -- the delay trace `eval delay_model=replay` reads
    queries: list = field(default_factory=list)
    overruns: int = 0
    starved: int = 0
    starved_ticks: list = field(default_factory=list)
    late: int = 0  # replies discarded: for a query older than the executing chunk
    underestimates: int = 0
    estimator: dict = field(default_factory=dict)  # the estimator's settings and prior (for replay)
    # A2C2 (a ``correct`` given): seconds of each corrected tick's head call, and the ticks whose
    # corrected action was not finite (the planned action was commanded instead)
    correct_s: list = field(default_factory=list)
    correct_fallback_ticks: list = field(default_factory=list)

    @property
    def measured_delays(self) -> list[int]:
        return [q["delay"] for q in self.queries[1:]]

    def trace(self) -> list[dict]:
        """The per-query records without arrays (JSON-ready)."""
        return [{k: v for k, v in q.items() if not isinstance(v, np.ndarray)} for q in self.queries]


def first_record(latency_s: float, **extra) -> dict:
    """The log record of the episode's first chunk (no delay: it is computed before the clock)."""
    return {"tick": 0, "used": 0, "delay": 0, "entry": 0, "estimate": 0, "estimate_raw": 0, "prefix_len": 0,
            "underestimate": False, "latency_s": float(latency_s), **extra}


# inflight=auto: the queries a robot keeps in flight for the method it runs. Pipelining (3)
# removes the held ticks of delays above P / 2 but replans every h_eff < d ticks: free for a
# policy that plans from the committed state (VLASH: 0.88 with one and with three in flight at
# 75 ms) and for RTC, whose guidance follows the chained prefix (four paired comparisons on the
# same delays, 11 : 26 episodes for three in flight, p = 0.02). The prefix-held finetunes lose
# to it where the delay passes their trained q_max or the interval halves (REMAC best 0.93 ->
# 0.78 at d = 5, the official preset 0.73 -> 0.06), so they pipeline two *within* the trained
# delays (``ChunkQueue(within=q_max)``; measured in docs/results/realtime.md); every method
# not measured keeps one.
AUTO_INFLIGHT = {"vlash": 3, "rtc": 3}
# the prefix-held finetunes: that many, within the trained q_max the handshake names (else 1)
AUTO_WITHIN = {"remac": 2, "ttrtc": 2}


def _auto(method: str, q_max: int) -> tuple[int, int | None]:
    """inflight=auto's (queries in flight, within) for ``method``."""
    m, q = str(method), int(q_max or 0)
    if m in AUTO_WITHIN and q > 0:
        return AUTO_WITHIN[m], q
    return AUTO_INFLIGHT.get(m, 1), None


def resolve_inflight(inflight, method: str, q_max: int = 0) -> int:
    """``inflight`` as a count: an int >= 1 as given, "auto" from the method (AUTO_INFLIGHT;
    AUTO_WITHIN when the finetune's trained ``q_max`` is known)."""
    if inflight == "auto":
        return _auto(method, q_max)[0]
    if isinstance(inflight, bool) or not isinstance(inflight, int) or inflight < 1:
        raise ValueError(f"inflight={inflight!r}: at least 1 query in flight, or auto")
    return int(inflight)


def resolve_within(inflight, method: str, q_max: int = 0) -> int | None:
    """The delay estimate up to which queries are pipelined (``ChunkQueue.within``): the
    finetune's trained q_max under inflight=auto, else None (no limit; an explicit count)."""
    return _auto(method, q_max)[1] if inflight == "auto" else None


def start_queue(log: RealtimeLog, first_chunk: np.ndarray, latency_s: float, dt: float, horizon: int,
                estimator_kw: dict, adaptive: bool, margin: int, carried: DelayEstimator | None = None,
                inflight: int = 1, within: int | None = None, **record) -> ChunkQueue:
    """The episode's queue from its first chunk (computed before the clock; its latency in
    ticks is the estimator's prior), with the first record and the settings in ``log``;
    ``carried``: the previous episode's estimator, whose measured delays this one continues
    from (recorded in the settings as ``carried``, for the replay)."""
    estimator = DelayEstimator(**estimator_kw)
    if carried is not None:
        estimator.load(carried.state())
    cq = ChunkQueue(len(first_chunk), horizon, estimator, adaptive=adaptive, margin=margin, inflight=inflight,
                    within=within)
    cq.start(first_chunk, prior=math.ceil(latency_s / dt))
    log.estimator = {**estimator.settings(), "prior": estimator.prior, "adaptive": bool(adaptive),
                     "margin": int(margin), "h": int(horizon), "inflight": int(inflight)}
    if within is not None:
        log.estimator["within"] = int(within)
    if carried is not None:
        log.estimator["carried"] = estimator.state()
    log.queries.append(first_record(latency_s, **record))
    return cq


class Link(Protocol):
    def poll(self, t: int, tick_time: float) -> list[tuple[int, np.ndarray, dict]]:
        """Replies usable at tick t (done by ``tick_time``): (query tick, chunk, info for the log)."""

    def can_send(self, t: int, queue: ChunkQueue) -> bool:
        """Whether a due query may go out now."""

    def send(self, query: Query, obs: dict) -> None:
        ...

    def spliced(self, t: int, record: dict) -> None:
        ...


def run_ticks(robot: Robot, steps: int, queue: ChunkQueue, link: Link, dt: float, log: RealtimeLog,
              stop: threading.Event | None = None, correct=None) -> RealtimeLog:
    """The wall-clock loop: ``queue.start(...)`` must have been given the first chunk.
    ``correct(obs, actions, index)`` (A2C2): every tick's action is corrected from an
    observation read that tick, at its index j in its chunk (ticks since the query it was
    planned from: the stale rows of the previous chunk keep theirs); a starved tick holds the
    last corrected action. A corrected action that is not finite is never commanded: the
    planned one (finite: replies are checked on decoding) is, and the tick is counted."""
    corrected = None
    clock = TickClock(dt)
    clock.start()
    try:
        for t in range(int(steps)):
            if stop is not None and stop.is_set():
                break
            tick_time, overrun = clock.wait(t)
            log.overruns += overrun
            for q_tick, chunk, info in sorted(link.poll(t, tick_time), key=lambda r: r[0]):
                rec = queue.arrive(t, q_tick, chunk)
                if rec is None:
                    log.late += 1
                    continue
                rec.update(info)
                log.queries.append(rec)
                link.spliced(t, rec)
            if queue.scheduled(t) and link.can_send(t, queue):
                link.send(queue.query(t), robot.get_observation())
            j = t - queue.offset
            action, cid, starved = queue.action(t)
            if correct is not None:
                if not starved:
                    o = {k: np.asarray(v)[None] for k, v in robot.get_observation().items()}
                    t0 = time.perf_counter()
                    fixed = np.asarray(correct(o, np.asarray(action)[None], np.array([j]))[0])
                    log.correct_s.append(time.perf_counter() - t0)
                    if fixed.shape != np.shape(action):
                        raise ValueError(f"the correction gave a {fixed.shape} action for a {np.shape(action)} one")
                    if not np.isfinite(fixed).all():
                        log.correct_fallback_ticks.append(t)
                        fixed = np.asarray(action)
                    corrected = fixed
                action = corrected if corrected is not None else action
            robot.send_action(action)
            log.actions.append(np.array(action))
            log.chunk_ids.append(cid)
    finally:
        log.starved, log.starved_ticks = queue.starved, queue.starved_ticks
        log.underestimates = queue.underestimates
    return log


class _ThreadLink:
    """The policy in a background thread of this process."""

    def __init__(self, requests: queue.Queue, results: queue.Queue):
        self.requests, self.results = requests, results
        self.waiting: list[tuple] = []

    def poll(self, t, tick_time):
        while True:
            try:
                item = self.results.get_nowait()
            except queue.Empty:
                break
            if isinstance(item, BaseException):
                raise RuntimeError(f"policy inference failed: {item!r}") from item
            self.waiting.append(item)
        ready = [w for w in self.waiting if w[3] <= tick_time]
        self.waiting = [w for w in self.waiting if w[3] > tick_time]
        return [(tick, chunk, {"latency_s": latency}) for tick, chunk, latency, _ in ready]

    def can_send(self, t, q):
        return q.can_pipeline

    def send(self, query, obs):
        self.requests.put((query.tick, obs, query.prefix, query.estimate, query.horizon, query.chain))

    def spliced(self, t, record):
        pass


class RealtimeRunner:
    def __init__(self, robot: Robot, strategy: Strategy, horizon: int, *, dt: float = 0.02, window: int = 40,
                 quantile: float = 0.95, cold_start: int = 1, rank: str = "predictive", adaptive: bool = True,
                 margin: int = 1, carry: bool = True, inflight: int | str = "auto", q_max: int = 0,
                 injected_latency: float = 0.0, seed: int = 0, timeout_s: float = 60.0):
        if strategy.schedule != "async" or strategy.ensemble:
            raise ValueError(
                f"the real-time runner executes latest-chunk async strategies; {strategy.name!r} is not one")
        if not 1 <= horizon <= strategy.chunk_size:
            raise ValueError(f"horizon must be in [1, P={strategy.chunk_size}], got {horizon}")
        self.robot, self.strategy, self.h = robot, strategy, int(horizon)
        self.dt, self.injected, self.timeout = float(dt), float(injected_latency), float(timeout_s)
        self.estimator_kw = {"window": int(window), "quantile": float(quantile), "cold_start": int(cold_start),
                             "rank": str(rank)}
        self.adaptive, self.margin, self.seed = bool(adaptive), int(margin), int(seed)
        # q_max: the finetune's trained delays (the server's handshake sends its run's)
        self.inflight = resolve_inflight(inflight, strategy.name, q_max)
        self.within = resolve_within(inflight, strategy.name, q_max)
        ChunkQueue(strategy.chunk_size, self.h, inflight=self.inflight, within=self.within)  # bad settings fail here
        self.carry, self.carried = bool(carry), None  # the last episode's estimator (carry=True)

    def _infer(self, requests: queue.Queue, results: queue.Queue) -> None:
        plan = PlanChain()  # the chunks answered this episode (chained queries' prefixes)
        while True:
            req = requests.get()
            if req is None:
                return
            tick, obs, prefix, est, horizon, chain = req
            t0 = time.perf_counter()
            try:
                prefix = plan.prefix(tick, chain, prefix)
                batch = {k: np.asarray(v)[None] for k, v in obs.items()}
                chunk = self.strategy.propose(batch, None if prefix is None else prefix[None],
                                              np.array([est]), horizon)[0]
            except BaseException as ex:  # hand the failure to the control loop
                results.put(ex)
                continue
            plan.record(tick, est, chunk)
            # the injected latency delays the reply's availability (a network hop, as the robot
            # client's): the thread is free for the next query meanwhile
            ready = time.perf_counter() + self.injected
            results.put((tick, chunk, ready - t0, ready))

    def run(self, steps: int) -> RealtimeLog:
        log = RealtimeLog()
        requests, results = queue.Queue(), queue.Queue()
        worker = threading.Thread(target=self._infer, args=(requests, results), daemon=True, name="policy")
        worker.start()
        self.strategy.reset(self.seed)
        try:
            requests.put((0, self.robot.get_observation(), None, 0, self.h, 0))
            try:
                item = results.get(timeout=self.timeout)
            except queue.Empty:
                raise RuntimeError(f"the policy gave no chunk within {self.timeout} s") from None
            if isinstance(item, BaseException):
                raise RuntimeError(f"policy inference failed: {item!r}") from item
            _, actions, latency, _ = item
            cq = start_queue(log, actions, latency, self.dt, self.h, self.estimator_kw, self.adaptive, self.margin,
                             carried=self.carried, inflight=self.inflight, within=self.within)
            self.carried = cq.estimator if self.carry else None
            run_ticks(self.robot, steps, cq, _ThreadLink(requests, results), self.dt, log,
                      correct=getattr(self.strategy, "correct", None))
        finally:
            requests.put(None)
            worker.join(timeout=self.timeout)
        return log
