"""The executor under a jittering true delay and on environments that end episodes
themselves (issue 33). ClockPolicy's chunk queried at step t has entry j = 100 t + j and
ClockEnv's state is the step, so each executed action names its query and entry; the
expected actions are rebuilt from the true delays the log records."""

from __future__ import annotations

import numpy as np
import pytest

from remac_ft.execution.delays import WindowMax
from remac_ft.execution.executor import run_episodes
from remac_ft.execution.strategies import make_strategy
from remac_ft.execution.toy import ClockEnv, ClockPolicy, identity_stats
from remac_ft.policies.runner import PolicyRunner

P, T = 8, 40


def _runner(pol):
    return PolicyRunner(pol, identity_stats(1, pol.action_dim))


def test_async_under_a_jittering_true_delay():
    """window_max: each chunk is executed from its own true arrival on (the latest arrived
    chunk, never the estimate's), and the estimate is the max of earlier true delays."""
    h, d = 3, 2
    pol = ClockPolicy(P)
    env = ClockEnv()
    seeds = [4, 5, 6]
    logs = run_episodes(env, make_strategy("remac", _runner(pol), _runner(pol)), seeds, horizon=h, delay=d,
                        episode_len=T, delay_model="window_max", window=2)
    acts = env.actions[:, :, 0]
    for i, log in enumerate(logs):
        trues = [q[1] for q in log.queries[1:]]
        assert len(set(trues)) > 1  # the delay did jitter (d - 1 .. d + 1)
        assert all(d - 1 <= x <= min(d + 1, h) for x in trues)
        arrivals = [(q[0], q[0] + q[1]) for q in log.queries]  # (query step, first step it may run)
        for t in range(T):
            tq = max(q for q, a in arrivals if a <= t)
            assert acts[t, i] == 100 * tq + (t - tq), (i, t)
        win = WindowMax(2, initial=d)
        for q in log.queries[1:]:
            assert q[2] == min(win.estimate(), P - h)
            win.observe(q[1])
    # the policy was told each query's estimate (one batched call while all agree)
    told = {}
    for c in pol.calls[1:]:
        dl = c["delay"]
        for k, t in enumerate(c["t"]):
            told.setdefault(int(t), []).append(int(dl[k]) if hasattr(dl, "__len__") else int(dl))
    for i, log in enumerate(logs):
        for q in log.queries[1:]:
            assert q[2] in told[q[0]]


def test_sync_under_a_jittering_true_delay_holds_for_the_true_delay():
    h, d = 3, 2
    pol = ClockPolicy(P)
    env = ClockEnv()
    logs = run_episodes(env, make_strategy("sync", _runner(pol)), [1, 2], horizon=h, delay=d, episode_len=T,
                        delay_model="window_max")
    acts = env.actions[:, :, 0]
    for i, log in enumerate(logs):
        exp, t = list(range(h)), h  # the first chunk: entries 0..h-1
        for q in log.queries[1:]:
            assert q[0] == t  # the next query comes h steps after the previous chunk arrived
            exp += [exp[-1]] * q[1] + [100 * t + j for j in range(h)]
            t += q[1] + h
        assert len({q[1] for q in log.queries[1:]}) > 1
        np.testing.assert_array_equal(acts[:, i], exp[:T])


class _EndsItself(ClockEnv):
    """An environment with ``done`` (as Kinetix has): episode i ends after step ends[i]."""

    def __init__(self, ends):
        super().__init__()
        self.ends = list(ends)

    def step(self, actions, mask=None):
        out = super().step(actions, mask)
        self._done = np.array([self.t > e for e in self.ends])
        return out

    @property
    def done(self):
        return self._done


@pytest.mark.parametrize("method", ["naive", "sync"])
def test_episodes_stop_when_the_environment_says_done(method):
    env = _EndsItself([4, 9, 100])
    pol = ClockPolicy(P)
    logs = run_episodes(env, make_strategy(method, _runner(pol)), [0, 1, 2], horizon=2, delay=1, episode_len=15)
    assert [len(log.actions) for log in logs] == [5, 10, 15]
    assert [len(log.rewards) for log in logs] == [5, 10, 15]
    masks = [m for _, m in env.steps]
    assert all(m is None for m in masks[:5])
    assert all(m.tolist() == [False, True, True] for m in masks[5:10])
    assert all(m.tolist() == [False, False, True] for m in masks[10:])
    # a finished episode is never queried again
    for c in pol.calls:
        for t in c["t"]:
            assert t < 15
    assert all(q[0] <= 4 for q in logs[0].queries) and all(q[0] <= 9 for q in logs[1].queries)


def test_all_done_ends_the_batch_early():
    env = _EndsItself([2, 3])
    logs = run_episodes(env, make_strategy("naive", _runner(ClockPolicy(P))), [0, 1], horizon=2, delay=1,
                        episode_len=50)
    assert len(env.steps) == 4 and [len(log.actions) for log in logs] == [3, 4]
