"""Strategies (RTC weights, BID selection, applicability) and delay models."""

import math
import warnings

import numpy as np
import pytest
import torch

from remac_ft.execution.delays import DelayModel, WindowMax, pair_error, valid_horizons
from remac_ft.execution.executor import run_episodes
from remac_ft.execution.strategies import (
    STRATEGIES, MissingPolicy, NotApplicable, bid_costs, make_strategy, rtc_weights,
)
from remac_ft.execution.toy import ClockEnv, ClockPolicy, identity_stats
from remac_ft.policies.runner import PolicyRunner

P = 8


def runner(policy, **stats_kw):
    return PolicyRunner(policy, identity_stats(policy.shape_meta.state_dim, policy.action_dim, **stats_kw))


def test_rtc_weights_formula():
    w = rtc_weights(8, 4, 1)
    c = np.array([3, 2, 1]) / 4  # c_i = (P - h - i)/(P - h - d + 1), i = 1..3
    np.testing.assert_allclose(w, [1, *(c * (np.exp(c) - 1) / (math.e - 1)), 0, 0, 0, 0], rtol=1e-6)
    w0 = rtc_weights(8, 2, 0)
    assert w0[0] == pytest.approx(6 / 7 * (math.exp(6 / 7) - 1) / (math.e - 1)) and np.all(w0[6:] == 0)
    assert np.all(np.diff(w0[:6]) < 0)
    np.testing.assert_array_equal(rtc_weights(8, 4, 4), [1, 1, 1, 1, 0, 0, 0, 0])


def test_rtc_strategy_passes_weights_prefix_and_delay():
    pol = ClockPolicy(P)
    run_episodes(ClockEnv(), make_strategy("rtc", runner(pol), rtc_beta=3.0), [0, 1], horizon=3, delay=2,
                 episode_len=10)
    call = pol.calls[1]
    assert call["method"] == "rtc" and call["delay"] == 2 and call["rtc_beta"] == 3.0
    np.testing.assert_allclose(call["rtc_weights"].numpy(), rtc_weights(P, 3, 2))
    assert call["prefix"].shape == (2, P, 2)


def test_rtc_with_differing_estimates_uses_each_delays_weights():
    pol = ClockPolicy(P)
    logs = run_episodes(ClockEnv(), make_strategy("rtc", runner(pol)), list(range(6)), horizon=3, delay=2,
                        episode_len=4, delay_model="noisy")
    est = [log.queries[1][2] for log in logs]
    calls = pol.calls[1:]
    assert sum(len(c["t"]) for c in calls) == 6
    for c in calls:
        np.testing.assert_allclose(c["rtc_weights"].numpy(), rtc_weights(P, 3, c["delay"]))
    assert sorted(c["delay"] for c in calls) == sorted(set(est))


def test_bid_costs_and_selection():
    prev = np.zeros((1, 4, 1))
    samples = np.zeros((1, 3, 4, 1))
    samples[0, 0, 0] = 1.0  # mismatch at i = 0 (weight 1)
    samples[0, 1, 1] = 1.0  # same mismatch at i = 1 (weight rho)
    samples[0, 2, 2] = 1.0  # outside the overlap (P - h = 2): free
    costs = bid_costs(samples, prev, overlap=2, rho=0.5)
    np.testing.assert_allclose(costs, [[1.0, 0.5, 0.0]])


def test_bid_one_batched_call_keeps_most_coherent_candidate():
    pol = ClockPolicy(P, noise=1.0)
    strat = make_strategy("bid", runner(pol), bid_samples=5, bid_rho=0.9)
    env = ClockEnv()
    run_episodes(env, strat, [0, 1], horizon=2, delay=1, episode_len=4)
    first, second = pol.calls
    assert len(first["t"]) == 2 and len(second["t"]) == 2 * 5  # one call, B * N rows
    cand = second["out"].numpy().reshape(2, 5, P, 2)
    prefix = np.zeros((2, P, 2))
    prefix[:, : P - 2] = first["out"].numpy()[:, 2:]  # previous chunk's rows h..P-1
    costs = bid_costs(cand, prefix, P - 2, 0.9)
    np.testing.assert_allclose(strat.last_costs, costs, rtol=1e-5)
    best = costs.argmin(1)
    # the kept candidate is the strictly cheapest one (no tie)
    for b in range(2):
        others = np.delete(costs[b], best[b])
        assert np.all(costs[b, best[b]] < others)
    # t = 3 = t_1 + d executes the kept candidate's entry d = 1
    np.testing.assert_allclose(env.actions[3], cand[[0, 1], best, 1], rtol=1e-6)


def test_bid_cost_uses_normalized_units():
    pol = ClockPolicy(4, noise=1.0)
    r = PolicyRunner(pol, {**identity_stats(1, 2), "action_std": torch.tensor([1.0, 100.0])})
    strat = make_strategy("bid", r, bid_samples=2)
    np.testing.assert_array_equal(strat.scale, [1.0, 100.0])


def test_not_applicable_and_missing_policy():
    act_like = ClockPolicy(P, methods=("none", "hold"))  # deterministic, no guided sampling
    for name in ("bid", "rtc", "remac+rtc"):
        r = runner(act_like)
        with pytest.raises(NotApplicable, match="not applicable"):
            make_strategy(name, r, r)
    with pytest.raises(NotApplicable, match="deterministic"):
        make_strategy("remac+bid", remac=runner(act_like))
    with pytest.raises(MissingPolicy, match="REMAC"):
        make_strategy("remac", base=runner(act_like))
    with pytest.raises(ValueError, match="unknown method"):
        make_strategy("magic", runner(act_like))
    assert {"sync", "naive", "te", "bid", "rtc", "remac", "remac+rtc", "remac+bid"} <= set(STRATEGIES)


def test_remac_bid_with_prefix_init_warns_that_candidates_coincide():
    pol = ClockPolicy(P, noise=1.0)
    with pytest.warns(UserWarning, match="identical candidates"):
        make_strategy("remac+bid", remac=runner(pol), init="prefix")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make_strategy("remac+bid", remac=runner(pol), init="noise")


def test_method_names_match_the_config_check():
    from remac_ft.config.loader import EVAL_METHODS
    from remac_ft.execution.strategies import A2C2_METHODS

    assert set(EVAL_METHODS) == set(STRATEGIES) | set(A2C2_METHODS)


def test_remac_naive_runs_the_finetuned_policy_without_the_prefix():
    base, tuned = ClockPolicy(P), ClockPolicy(P)
    run_episodes(ClockEnv(), make_strategy("remac+naive", runner(base), runner(tuned)), [0, 1], horizon=3,
                 delay=2, episode_len=10)
    assert not base.calls and len(tuned.calls) > 1
    assert all(c["method"] == "none" and c["prefix"] is None for c in tuned.calls)


def test_valid_pairs():
    assert valid_horizons(0, 8) == list(range(1, 9))
    assert valid_horizons(2, 8) == [2, 3, 4, 5, 6]
    assert valid_horizons(4, 8) == [4]
    assert valid_horizons(5, 8) == []
    assert "d > h" in pair_error(3, 2, 8) and "h + d > P" in pair_error(3, 6, 8)
    assert "h=0" in pair_error(0, 0, 8) and pair_error(2, 3, 8) is None


def _draw(kind, d, h, n=3000, seed=0, window=3):
    m = DelayModel(kind, d, P, h, np.random.default_rng(seed), window)
    return np.array([m.next() for _ in range(n)])


def test_delay_models():
    f = _draw("fixed", 2, 3)
    assert np.all(f == 2)
    nz = _draw("noisy", 2, 3)
    assert np.all(nz[:, 0] == 2) and set(nz[:, 1]) == {1, 2, 3}
    assert set(_draw("noisy", 0, 4)[:, 1]) == {0, 1}
    assert set(_draw("noisy", 4, 4)[:, 1]) == {3, 4}  # clipped to P - h = 4
    sp = _draw("spiky", 1, 2)
    assert np.all(sp[:, 0] == 1) and set(sp[:, 1]) == {1, 6}
    assert 0.07 < np.mean(sp[:, 1] == 6) < 0.13
    np.testing.assert_array_equal(_draw("noisy", 2, 3, seed=4), _draw("noisy", 2, 3, seed=4))


def test_window_max_estimates_from_past_measurements():
    wm = _draw("window_max", 2, 3, n=200, window=3)
    true, est = wm[:, 0], wm[:, 1]
    assert set(true) == {1, 2, 3}  # the true delay jitters (clipped to min(h, P - h) = 3)
    assert est[0] == 2  # nothing measured yet: the nominal d
    for k in range(1, len(wm)):
        assert est[k] == true[max(0, k - 3):k].max()
    assert set(_draw("window_max", 3, 3)[:, 0]) == {2, 3}  # d + 1 > h is clipped
    w = WindowMax(2, initial=7)
    assert w.estimate() == 7
    w.observe(1), w.observe(4), w.observe(2)
    assert w.estimate() == 4


@pytest.mark.parametrize("kind", ["flow", "diffusion", "act"])
def test_shipped_policies_under_every_method(kind):
    from remac_ft.policies import ShapeMeta, build_policy

    cfg = {"chunk_size": P, "dim": 32, "num_heads": 2}
    cfg.update({"num_layers": 1, "num_steps": 2} if kind != "act" else
               {"vae_layers": 1, "encoder_layers": 1, "decoder_layers": 1})
    torch.manual_seed(0)
    pol = build_policy(kind, cfg, ShapeMeta(1, 2))
    r = PolicyRunner(pol, identity_stats(1, 2, action_mean=[0.5, -0.5]))
    ran = []
    for name in STRATEGIES:
        try:
            strat = make_strategy(name, r, r, ttrtc=r, vlash=r, bid_samples=3)
        except NotApplicable:
            # vlash: a 1-D state holds no joint position for the committed action to replace
            assert name == "vlash" or (kind == "act" and name in ("bid", "rtc", "remac+rtc", "remac+bid"))
            continue
        run_episodes(ClockEnv(), strat, [0, 1, 2], horizon=3, delay=2, episode_len=10, delay_model="noisy")
        ran.append(name)
    assert len(ran) == (6 if kind == "act" else len(STRATEGIES) - 1)
    # prefix-preserved sampling returns the held rows (< d) equal to the prefix
    strat = make_strategy("remac", remac=r)
    strat.reset(0)
    prefix = np.zeros((2, P, 2), dtype=np.float32)
    prefix[:, : P - 3] = np.random.default_rng(0).normal(size=(2, P - 3, 2))
    out = strat.propose({"state": np.ones((2, 1), np.float32)}, prefix, np.array([2, 2]), 3)
    np.testing.assert_allclose(out[:, :2], prefix[:, :2], atol=1e-5)
    assert not np.allclose(out[:, 2:P - 3], prefix[:, 2:P - 3])
