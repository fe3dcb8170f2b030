"""The simulated async executor follows SPEC section 5 step by step.

ClockPolicy's chunk queried at step t has entry j = 100 t + j, and ClockEnv's state is the
step, so every executed action names (query time, chunk entry). The expected sequences
below are written from the protocol's wording, independently of the executor's
"latest arrived chunk" rule.
"""

import numpy as np
import pytest
import torch

from remac_ft.execution.executor import run_episodes
from remac_ft.execution.strategies import make_strategy
from remac_ft.execution.toy import ClockEnv, ClockPolicy, identity_stats
from remac_ft.policies.runner import PolicyRunner

P, T = 8, 30


def runner(policy):
    return PolicyRunner(policy, identity_stats(policy.shape_meta.state_dim, policy.action_dim))


def expected_async(h, d):
    exp = [None] * T
    for t in range(min(h, T)):  # first chunk (no delay): entries 0..h-1
        exp[t] = 100 * 0 + t
    k = 1
    while k * h < T:
        tk, prev = k * h, (k - 1) * h
        for j in range(d):  # during [t_k, t_k + d): previous chunk's entries h..h+d-1
            if tk + j < T:
                exp[tk + j] = 100 * prev + h + j
        for j in range(d, h + d):  # during [t_k + d, t_k + h + d): new entries d..h+d-1
            if tk + j < T:
                exp[tk + j] = 100 * tk + j
        k += 1
    return exp


def expected_sync(h, d):
    exp, queries = [], [0]
    exp += [j for j in range(h)]
    while len(exp) < T:
        tq = len(exp)
        queries.append(tq)
        exp += [exp[-1]] * d  # hold the last commanded action while the chunk is computed
        exp += [100 * tq + j for j in range(h)]
    return exp[:T], [q for q in queries if q < T]


PAIRS = [(0, 1), (0, 3), (0, 8), (1, 1), (1, 4), (2, 3), (2, 6), (3, 5), (4, 4)]


@pytest.mark.parametrize("d,h", PAIRS)
def test_naive_executes_protocol(d, h):
    pol = ClockPolicy(P)
    env = ClockEnv()
    logs = run_episodes(env, make_strategy("naive", runner(pol)), [11, 12], horizon=h, delay=d, episode_len=T)
    got = env.actions[:, :, 0]
    exp = np.array(expected_async(h, d), dtype=float)
    np.testing.assert_array_equal(got[:, 0], exp)
    np.testing.assert_array_equal(got[:, 1], exp)
    # one batched call per decision step, at t_k = k h, with both episodes
    assert [c["t"] for c in pol.calls] == [[float(t)] * 2 for t in range(0, T, h)]
    assert all(c["method"] == "none" and c["prefix"] is None for c in pol.calls)
    assert [q[0] for q in logs[0].queries] == list(range(0, T, h))
    assert all(q[1:] == (d, d) for q in logs[0].queries[1:]) and logs[0].queries[0] == (0, 0, 0)


@pytest.mark.parametrize("d,h", PAIRS)
def test_sync_holds_then_executes_from_entry_zero(d, h):
    pol = ClockPolicy(P)
    env = ClockEnv()
    run_episodes(env, make_strategy("sync", runner(pol)), [3], horizon=h, delay=d, episode_len=T)
    exp, queries = expected_sync(h, d)
    np.testing.assert_array_equal(env.actions[:, 0, 0], np.array(exp, dtype=float))
    assert [c["t"][0] for c in pol.calls] == queries


def test_sync_equals_naive_at_zero_delay():
    a = ClockEnv()
    b = ClockEnv()
    run_episodes(a, make_strategy("sync", runner(ClockPolicy(P))), [0], horizon=3, delay=0, episode_len=T)
    run_episodes(b, make_strategy("naive", runner(ClockPolicy(P))), [0], horizon=3, delay=0, episode_len=T)
    np.testing.assert_array_equal(a.actions, b.actions)


@pytest.mark.parametrize("d,h", [(0, 2), (2, 3), (3, 5)])
def test_hold_gets_prefix_and_delay(d, h):
    pol = ClockPolicy(P)
    env = ClockEnv()
    run_episodes(env, make_strategy("remac", remac=runner(pol)), [5], horizon=h, delay=d, episode_len=T)
    first, *later = pol.calls
    assert first["prefix"] is None and first["delay"] == 0
    for k, call in enumerate(later, start=1):
        assert call["method"] == "hold" and call["delay"] == d
        pre = call["prefix"][0, :, 0].numpy()
        prev = (k - 1) * h
        np.testing.assert_allclose(pre[: P - h], 100 * prev + h + np.arange(P - h))  # prev rows h..P-1
        np.testing.assert_array_equal(pre[P - h:], 0.0)
    # the same schedule as naive: the policy's output is executed the same way
    np.testing.assert_array_equal(env.actions[:, 0, 0], expected_async(h, d))


def test_prefix_rest_is_zero_in_normalized_units():
    pol = ClockPolicy(P)
    stats = identity_stats(1, 2, action_mean=[5.0, -3.0])
    run_episodes(ClockEnv(), make_strategy("remac", remac=PolicyRunner(pol, stats)), [0], horizon=3,
                 delay=1, episode_len=8)
    pre = pol.calls[1]["prefix"][0]
    assert torch.all(pre[P - 3:] == 0) and torch.all(pre[: P - 3] != 0)


def test_temporal_ensembling_weights_arrived_chunks():
    m, h, d = 1.0, 1, 1
    pol = ClockPolicy(4)
    env = ClockEnv()
    run_episodes(env, make_strategy("te", runner(pol), te_m=m), [0], horizon=h, delay=d, episode_len=10)
    got = env.actions[:, 0, 0]
    assert got[0] == 0 and got[1] == 1  # only the first chunk has arrived
    w = np.exp(-m * np.arange(2))  # t = 2: chunks of t=0 (oldest) and t=1 (arrived at 2)
    assert got[2] == pytest.approx((w[0] * 2 + w[1] * 101) / w.sum())
    for t in range(4, 10):  # chunks queried at t-3..t-1 have arrived and cover t (P = 4)
        qs = [q for q in range(t - 3, t)]
        vals = np.array([100 * q + (t - q) for q in qs])
        w = np.exp(-m * np.arange(len(qs)))
        assert got[t] == pytest.approx((w * vals).sum() / w.sum())


def test_noise_and_displacement_are_seeded_and_recorded():
    kw = dict(horizon=2, delay=1, episode_len=20, action_noise_std=0.1, displace_prob=1.0, displace_max=0.05)
    e1, e2 = ClockEnv(), ClockEnv()
    l1 = run_episodes(e1, make_strategy("naive", runner(ClockPolicy(P))), [7, 8], **kw)
    run_episodes(e2, make_strategy("naive", runner(ClockPolicy(P))), [7, 8], **kw)
    np.testing.assert_array_equal(e1.actions, e2.actions)
    commanded = np.stack(l1[0].actions)
    noise = e1.actions[:, 0] - commanded
    assert 0.05 < noise.std() < 0.2
    for i, log in enumerate(l1):
        disp = log.displacement
        assert disp is not None and 1 <= disp["step"] < 20 and np.hypot(*disp["offset"]) <= 0.05
        assert (disp["step"], i, tuple(disp["offset"])) in e1.displaced
    assert l1[0].displacement != l1[1].displacement


def test_noisy_estimate_reaches_policy():
    pol = ClockPolicy(P)
    logs = run_episodes(ClockEnv(), make_strategy("remac", remac=runner(pol)), [1, 2, 3], horizon=3, delay=2,
                        episode_len=60, delay_model="noisy")
    for k, call in enumerate(pol.calls[1:], start=1):
        est = [log.queries[k][2] for log in logs]
        got = call["delay"].tolist() if torch.is_tensor(call["delay"]) else [call["delay"]] * 3
        assert got == est
    ests = {q[2] for log in logs for q in log.queries[1:]}
    assert ests == {1, 2, 3} and all(q[1] == 2 for log in logs for q in log.queries[1:])


def test_invalid_pair_is_an_error():
    with pytest.raises(ValueError, match="h \\+ d > P"):
        run_episodes(ClockEnv(), make_strategy("naive", runner(ClockPolicy(P))), [0], horizon=6, delay=3,
                     episode_len=5)
    with pytest.raises(ValueError, match="d > h"):
        run_episodes(ClockEnv(), make_strategy("naive", runner(ClockPolicy(P))), [0], horizon=2, delay=3,
                     episode_len=5)


class _SucceedsAt5(ClockEnv):
    """Episode 0 reaches reward 4 at step index 5; episode 1 never does."""

    def step(self, actions, mask=None):
        obs, rewards, successes = super().step(actions, mask)
        if self.t - 1 >= 5:
            rewards[0], successes[0] = 4.0, True
        return obs, rewards, successes


@pytest.mark.parametrize("stop", [False, True])
def test_stop_on_success(stop):
    env = _SucceedsAt5()
    logs = run_episodes(env, make_strategy("naive", runner(ClockPolicy(P))), [0, 1], horizon=2, delay=1,
                        episode_len=12, stop_on_success=stop)
    assert logs[0].success and not logs[1].success
    assert len(logs[1].rewards) == 12
    if stop:  # episode 0 is not stepped after its first success
        assert len(logs[0].rewards) == len(logs[0].actions) == 6
        masks = [m for _, m in env.steps]
        assert all(m is None for m in masks[:6]) and all(m.tolist() == [False, True] for m in masks[6:])
    else:
        assert len(logs[0].rewards) == 12 and all(m is None for _, m in env.steps)


class _HoldingClock(ClockPolicy):
    """ClockPolicy whose "hold" chunks keep the prefix's first ``delay`` rows (REMAC's sampling)."""

    def predict_chunk(self, obs, prefix=None, delay=0, *, method="hold", **kw):
        out = super().predict_chunk(obs, prefix, delay, method=method, **kw)
        if prefix is not None and method == "hold":
            d = int(delay) if not torch.is_tensor(delay) else int(delay.max())
            out[:, :d] = prefix[:, :d]
        return out


def test_min_delay_tells_the_floor_and_runs_as_if_the_reply_came_there():
    """eval.min_delay: a query at d = 3 is told 4; the chunk is spliced at 3, and its row 3 is
    the held prefix, so the robot executes exactly what a fixed d = 4 executes."""
    h = 4
    runs = {}
    for d, floor in [(3, 4), (4, 0), (3, 0)]:
        pol, env = _HoldingClock(P), ClockEnv()
        run_episodes(env, make_strategy("remac", remac=runner(pol), min_delay=floor), [5], horizon=h, delay=d,
                     episode_len=T)
        runs[(d, floor)] = (env.actions[:, 0, 0].copy(), [c["delay"] for c in pol.calls[1:]])
    assert runs[(3, 4)][1] == [4] * len(runs[(3, 4)][1])  # told the floor
    assert runs[(3, 0)][1] == [3] * len(runs[(3, 0)][1])
    np.testing.assert_array_equal(runs[(3, 4)][0], runs[(4, 0)][0])
    assert not np.array_equal(runs[(3, 0)][0], runs[(4, 0)][0])


def test_min_delay_stays_within_the_held_rows_and_reaches_rtc():
    pol = ClockPolicy(P)
    strat = make_strategy("remac", remac=runner(pol), min_delay=4)
    obs = {"state": np.zeros((2, 1), dtype=np.float32)}
    prefix = np.zeros((2, P, 2), dtype=np.float32)
    strat.propose(obs, prefix, np.array([1, 5]), 2)  # P - h = 6 rows held: the floor 4 fits
    assert pol.calls[-1]["delay"].tolist() == [4, 5]
    strat.propose(obs, prefix, np.array([0, 1]), 6)  # 2 rows held: told 2, never a row it lacks
    assert pol.calls[-1]["delay"] == 2
    rtc = ClockPolicy(P)  # RTC is told the floor too: its weights are built for it
    make_strategy("rtc", runner(rtc), min_delay=4).propose(obs, prefix, np.array([1, 1]), 2)
    assert rtc.calls[-1]["method"] == "rtc" and rtc.calls[-1]["delay"] == 4
    with pytest.raises(ValueError, match="min_delay"):
        make_strategy("remac", remac=runner(ClockPolicy(P)), min_delay=-1)


def test_min_delay_is_checked():
    from remac_ft.config.loader import ConfigError, load_config

    with pytest.raises(ConfigError, match="eval.min_delay"):
        load_config(["recipe=flow_transfer_cube", "eval.min_delay=-1"], command="eval")
    assert load_config(["recipe=flow_transfer_cube", "eval.min_delay=4"], command="eval").eval.min_delay == 4
