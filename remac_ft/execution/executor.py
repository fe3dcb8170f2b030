"""The simulated asynchronous executor (SPEC section 5), many episodes in lockstep.

Protocol (RTC's simulated one). At t = 0 the first chunk is computed from o_0 with no
delay. Then every h steps, at t_k = k h, the policy is queried with o_{t_k}; the chunk
arrives d steps later. Entry j of the chunk queried at t_k is meant for step t_k + j, and
every step executes the *latest arrived* chunk; that gives exactly the protocol's
schedule: during [t_k, t_k + d) the previous chunk's entries h..h+d-1, during
[t_k + d, t_k + h + d) the new chunk's entries d..h+d-1 (and the first chunk's
entries 0..h+d-1). The robot never idles. ``sync`` instead queries, holds the last
commanded action for d steps, executes the new chunk's entries 0..h-1, and queries again.

The prefix sent with a query is A_p (P x D): rows 0..P-h-1 are the previous chunk's rows
h..P-1 (the actions planned for t_k, t_k + 1, ...), the rest zeros (in normalized units:
the runner's ``prefix_len``).

An environment with a ``done`` attribute (Kinetix: solved, failed or out of time) ends
its episodes itself; they stop there. ALOHA episodes always run ``episode_len`` steps.

Perturbations (off by default): Gaussian noise on every executed action (the metrics see
the commanded action), and an object displacement applied just before the step it was
drawn for (o_{s+1} is the first observation that shows it).

``trace`` (``delay_model="replay"``): the true delay of every query comes from a recorded
trace (``execution.traces``), with no d <= min(h, P - h) limit, and each episode runs on
``execution.schedule.ChunkQueue``, the rules of the real-time loops: estimate from
``DelayEstimator`` (the trace's settings), adaptive schedule, the trace's ``inflight``
queries at once (chained prefixes: ``execution.chain``), a chunk
that runs out holds the last action (counted ``starved``) and the reply is spliced at the
arrival tick at entry min(d, actions executed). On a constant trace with d <= min(h, P - h)
it is the fixed protocol above, step for step.

All episodes of a batch step together; at every step the episodes that are due for a
query (all of them under a fixed delay; a subset under ``sync`` with a jittering delay)
are answered by ONE ``strategy.propose`` call. Randomness is per episode, seeded by the
episode's env seed (delay noise, action noise, displacement), so an episode's perturbations
do not depend on which batch it ran in; the policy's sampling noise is seeded per batch.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from remac_ft.envs.aloha import SUCCESS_REWARD
from remac_ft.execution.chain import PlanChain
from remac_ft.execution.delays import DelayModel, check_pair
from remac_ft.execution.estimate import DelayEstimator
from remac_ft.execution.schedule import ChunkQueue
from remac_ft.execution.strategies import Strategy
from remac_ft.execution.traces import Trace, TraceEpisode

# independent random streams of one episode
_DELAY, _NOISE, _DISPLACE = 0, 1, 2
NOISE_STREAM = _NOISE  # the real-time SimRobot draws its action noise from the same stream


@dataclass
class Chunk:
    actions: np.ndarray  # (P, D) raw units
    offset: int  # the step entry 0 is meant for
    arrival: int  # first step at which it may be executed
    index: int  # query index k


@dataclass
class EpisodeLog:
    """What one episode did; ``remac_ft.execution.metrics`` turns it into numbers."""

    seed: int
    actions: list = field(default_factory=list)  # commanded actions (before perturbation noise)
    chunk_ids: list = field(default_factory=list)  # index of the newest chunk behind each action
    rewards: list = field(default_factory=list)
    queries: list = field(default_factory=list)  # (t, true delay, estimate) per query
    displacement: dict | None = None
    success: bool = False
    starved: int = 0  # replay: ticks on which the chunk had run out (last action held)
    underestimates: int = 0  # replay: queries whose true delay exceeded the estimator's value
    correct_fallbacks: int = 0  # A2C2: steps whose correction was non-finite (the planned action ran)


class _Track:
    """Per-episode executor state."""

    def __init__(self, seed: int, delays: DelayModel | None, replay: TraceEpisode | None = None):
        self.chunks: list[Chunk] = []
        self.next_query = 0
        self.last: np.ndarray | None = None
        self.delays = delays
        self.log = EpisodeLog(seed)
        self.replay = replay  # replay: the episode's recorded delays, and its queue
        self.cq: ChunkQueue | None = None
        self.plan: PlanChain | None = None  # replay: the chunks answered (chained queries' prefixes)
        self.arrivals: list[tuple[int, int, np.ndarray]] = []  # (tick usable, query tick, chunk)

    def splice(self, t: int) -> None:
        for item in sorted((a for a in self.arrivals if a[0] <= t), key=lambda a: (a[0], a[1])):
            self.cq.arrive(t, item[1], item[2])
        self.arrivals = [a for a in self.arrivals if a[0] > t]

    def prefix(self, t: int, chunk_size: int) -> np.ndarray:
        prev = self.chunks[-1]
        s = t - prev.offset
        a_p = np.zeros_like(prev.actions)
        a_p[: chunk_size - s] = prev.actions[s:]
        return a_p


def _action(tr: _Track, t: int, strategy: Strategy, horizon: int, chunk_size: int) -> tuple[np.ndarray, int]:
    a, cid, _ = _entry(tr, t, strategy, horizon, chunk_size)
    return a, cid


def _entry(tr: _Track, t: int, strategy: Strategy, horizon: int, chunk_size: int) -> tuple[np.ndarray, int, int]:
    """(action, chunk id, its position in the chunk; -1 for a held or ensembled action)."""
    tr.chunks = [c for c in tr.chunks if c.offset + chunk_size > t or c is tr.chunks[-1]]
    arrived = [c for c in tr.chunks if c.arrival <= t]
    if strategy.ensemble:
        cover = [c for c in arrived if c.offset <= t < c.offset + chunk_size]
        w = np.exp(-strategy.te_m * np.arange(len(cover)))  # cover is oldest first
        acts = np.stack([c.actions[t - c.offset] for c in cover])
        return (w[:, None] * acts).sum(0) / w.sum(), cover[-1].index, -1
    c = arrived[-1]
    j = t - c.offset
    if strategy.schedule == "sync" and j >= horizon:
        return tr.last, c.index, -1  # waiting for the next chunk: hold the last command
    if j >= chunk_size:
        raise RuntimeError(f"executor bug: step {t} needs entry {j} of a {chunk_size}-step chunk")
    return c.actions[j], c.index, j


def run_episodes(
    env,
    strategy: Strategy,
    seeds: list[int],
    *,
    horizon: int,
    delay: int,
    episode_len: int,
    delay_model: str = "fixed",
    window: int = 5,
    action_noise_std: float = 0.0,
    displace_prob: float = 0.0,
    displace_max: float = 0.05,
    stop_on_success: bool = False,
    policy_seed: int | None = None,
    trace: Trace | None = None,
) -> list[EpisodeLog]:
    """Run ``len(seeds)`` episodes in lockstep on ``env`` (a ``VectorAlohaEnv`` or anything
    with its reset/step/displace) and return one ``EpisodeLog`` each. ``trace`` (with
    ``delay_model="replay"``): the delays of a recorded trace (``delay`` is then unused)."""
    p, h = strategy.chunk_size, int(horizon)
    n = len(seeds)
    replay = delay_model == "replay"
    if replay:
        if trace is None:
            raise ValueError("delay_model=replay needs a trace (eval.trace=FILE: a `remac-ft robot out=` file)")
        if strategy.schedule != "async" or strategy.ensemble:
            raise ValueError(f"delay_model=replay runs latest-chunk async strategies (the real-time loop's); "
                             f"{strategy.name!r} is not one")
        if not 1 <= h <= p:
            raise ValueError(f"horizon must be in [1, P={p}], got {h}")
        tracks = [_Track(s, None, trace.for_episode(s, i)) for i, s in enumerate(seeds)]
    else:
        check_pair(delay, h, p)
        tracks = [
            _Track(s, DelayModel(delay_model, delay, p, h, np.random.default_rng([s, _DELAY]), window))
            for s in seeds
        ]
    noise_rngs = [np.random.default_rng([s, _NOISE]) for s in seeds]
    for tr, s in zip(tracks, seeds):
        rng = np.random.default_rng([s, _DISPLACE])
        if displace_prob > 0 and rng.random() < displace_prob and episode_len > 1:
            r, th = displace_max * np.sqrt(rng.random()), 2 * np.pi * rng.random()
            tr.log.displacement = {"step": int(rng.integers(1, episode_len)),
                                   "offset": [float(r * np.cos(th)), float(r * np.sin(th))]}
    if policy_seed is None:
        policy_seed = int(np.random.SeedSequence([int(seeds[0]), n, int(delay), h]).generate_state(1)[0])
    strategy.reset(policy_seed)

    obs = env.reset(list(seeds))
    active = np.ones(n, dtype=bool)
    for t in range(int(episode_len)):
        if replay:
            _replay_queries(strategy, tracks, active, obs, t, h, p, trace.estimator)
        else:
            due = [i for i in range(n) if active[i] and tracks[i].next_query == t]
            if due:
                _query(strategy, tracks, due, obs, t, h, p)
        dim = (tracks[0].cq.cur if replay else tracks[0].chunks[-1].actions).shape[-1]
        actions = np.zeros((n, dim))
        live = np.flatnonzero(active)
        entries = [_replay_entry(tracks[i], t) if replay else _entry(tracks[i], t, strategy, h, p) for i in live]
        correct = getattr(strategy, "correct", None)  # A2C2: per executed action, from o_t
        fix = [r for r, e in enumerate(entries) if e[2] >= 0] if correct is not None else []
        if fix:
            fixed = correct({k: np.asarray(v)[live[fix]] for k, v in obs.items()},
                            np.stack([entries[r][0] for r in fix]), np.array([entries[r][2] for r in fix]))
            for k, r in enumerate(fix):
                if np.isfinite(fixed[k]).all():  # else the planned action runs, as on the robot
                    entries[r] = (fixed[k],) + tuple(entries[r][1:])
                else:
                    tracks[live[r]].log.correct_fallbacks += 1
        for i, (a, cid, _) in zip(live, entries):
            tr = tracks[i]
            tr.last = a
            tr.log.actions.append(np.array(a, dtype=np.float32))
            tr.log.chunk_ids.append(cid)
            actions[i] = a
            if action_noise_std > 0:
                actions[i] = a + noise_rngs[i].normal(0.0, action_noise_std, size=a.shape)
            if tr.log.displacement is not None and tr.log.displacement["step"] == t:
                env.displace(i, tr.log.displacement["offset"])
        obs, rewards, successes = env.step(actions, None if active.all() else active)
        for i in np.flatnonzero(active):
            log = tracks[i].log
            log.rewards.append(float(rewards[i]))
            if successes[i] or rewards[i] >= SUCCESS_REWARD:
                log.success = True
                if stop_on_success:
                    active[i] = False
        ended = getattr(env, "done", None)  # environments that end episodes themselves (Kinetix)
        if ended is not None:
            active &= ~np.asarray(ended, dtype=bool)
        if not active.any():
            break
    for tr in tracks:
        if tr.cq is not None:
            tr.log.starved, tr.log.underestimates = tr.cq.starved, tr.cq.underestimates
    return [tr.log for tr in tracks]


def _replay_entry(tr: _Track, t: int) -> tuple[np.ndarray, int, int]:
    """Replay: (action, chunk id, its position in the chunk; -1 when the chunk ran out and
    the last commanded action is held)."""
    j = t - tr.cq.offset
    a, cid, starved = tr.cq.action(t)
    if starved:
        return (tr.last if tr.last is not None else a), cid, -1
    return a, cid, j


def _replay_queries(strategy: Strategy, tracks: list[_Track], active, obs: dict, t: int, h: int, p: int,
                    settings: dict) -> None:
    """One tick of the replayed real-time loop: splice what arrives, send the due queries
    (one policy call per distinct prefix length), splice zero-delay replies."""
    live = [i for i in np.flatnonzero(active)]
    if t == 0:  # the first chunk of every episode, no prefix, before the clock
        chunks = np.asarray(strategy.propose(_rows(obs, live), None, np.zeros(len(live), dtype=np.int64), h))
        for row, i in enumerate(live):
            tr = tracks[i]
            est = DelayEstimator.recorded(settings, tr.replay.carried)  # carried: the robot's earlier episodes
            tr.cq = ChunkQueue(p, h, est, adaptive=bool(settings.get("adaptive", True)),
                               margin=int(settings.get("margin", 1)), inflight=int(settings.get("inflight", 1)),
                               within=settings.get("within"))
            tr.cq.start(chunks[row], prior=tr.replay.prior)
            tr.plan = PlanChain()
            tr.log.queries.append((0, 0, 0))
    for i in live:
        tracks[i].splice(t)
    due = [i for i in live if tracks[i].cq.scheduled(t) and tracks[i].cq.can_pipeline]
    queries = {i: tracks[i].cq.query(t) for i in due}
    prefixes = {i: tracks[i].plan.prefix(t, queries[i].chain, queries[i].prefix) for i in due}
    for key in sorted({(queries[i].prefix is None, queries[i].horizon) for i in due}):
        sel = [i for i in due if (queries[i].prefix is None, queries[i].horizon) == key]
        prefix = None if key[0] else np.stack([prefixes[i] for i in sel])
        est = np.array([queries[i].estimate for i in sel], dtype=np.int64)
        chunks = np.asarray(strategy.propose(_rows(obs, sel), prefix, est, key[1]))
        for row, i in enumerate(sel):
            tr = tracks[i]
            d = tr.replay.delay(len(tr.log.queries) - 1)
            tr.plan.record(t, queries[i].estimate, chunks[row])
            tr.arrivals.append((t + d, t, chunks[row]))
            tr.log.queries.append((t, int(d), int(queries[i].estimate)))
    for i in due:
        tracks[i].splice(t)


def _rows(obs: dict, idx) -> dict:
    return {k: np.asarray(v)[idx] for k, v in obs.items()}


def _query(strategy: Strategy, tracks: list[_Track], due: list[int], obs: dict, t: int, h: int, p: int) -> None:
    first = [tracks[i].next_query == 0 and not tracks[i].chunks for i in due]
    if any(first) and not all(first):
        raise RuntimeError("executor bug: a batch mixes first and later queries")
    pairs = [(0, 0) if first[0] else tracks[i].delays.next() for i in due]
    est = np.array([e for _, e in pairs], dtype=np.int64)
    prefix = None if first[0] else np.stack([tracks[i].prefix(t, p) for i in due])
    sub = {k: np.asarray(v)[due] for k, v in obs.items()}
    chunks = np.asarray(strategy.propose(sub, prefix, est, h))
    for row, i in enumerate(due):
        tr = tracks[i]
        true = pairs[row][0]
        k = len(tr.log.queries)
        tr.log.queries.append((t, int(true), int(est[row])))
        if strategy.schedule == "sync":
            tr.chunks.append(Chunk(chunks[row], t + true, t + true, k))
            tr.next_query = t + true + h
        else:
            tr.chunks.append(Chunk(chunks[row], t, t + true, k))
            tr.next_query = t + h
