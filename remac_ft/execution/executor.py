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
from remac_ft.execution.delays import DelayModel, check_pair
from remac_ft.execution.strategies import Strategy

# independent random streams of one episode
_DELAY, _NOISE, _DISPLACE = 0, 1, 2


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


class _Track:
    """Per-episode executor state."""

    def __init__(self, seed: int, delays: DelayModel):
        self.chunks: list[Chunk] = []
        self.next_query = 0
        self.last: np.ndarray | None = None
        self.delays = delays
        self.log = EpisodeLog(seed)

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
) -> list[EpisodeLog]:
    """Run ``len(seeds)`` episodes in lockstep on ``env`` (a ``VectorAlohaEnv`` or anything
    with its reset/step/displace) and return one ``EpisodeLog`` each."""
    p, h = strategy.chunk_size, int(horizon)
    check_pair(delay, h, p)
    n = len(seeds)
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
        due = [i for i in range(n) if active[i] and tracks[i].next_query == t]
        if due:
            _query(strategy, tracks, due, obs, t, h, p)
        actions = np.zeros((n, tracks[0].chunks[-1].actions.shape[-1]))
        live = np.flatnonzero(active)
        entries = [_entry(tracks[i], t, strategy, h, p) for i in live]
        correct = getattr(strategy, "correct", None)  # A2C2: per executed action, from o_t
        if correct is not None and len(live):
            fixed = correct({k: np.asarray(v)[live] for k, v in obs.items()},
                            np.stack([e[0] for e in entries]), np.array([e[2] for e in entries]))
            entries = [(fixed[r], cid, j) for r, (_, cid, j) in enumerate(entries)]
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
    return [tr.log for tr in tracks]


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
