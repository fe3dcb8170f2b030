"""VLASH: the offset transform of a training batch, the shifted query at inference, and the
finetune end to end (fit -> RUN/vlash -> eval `vlash`)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from remac_ft.execution.strategies import make_strategy
from remac_ft.execution.toy import ClockPolicy, identity_stats
from remac_ft.policies.runner import PolicyRunner
from remac_ft.vlash.offsets import action_as_state, offset_batch
from remac_ft.vlash.train import draw_offsets

P, D, S = 8, 2, 5


def stats():
    return {"state_mean": torch.arange(S).float(), "state_std": torch.full((S,), 2.0),
            "action_mean": torch.tensor([1.0, -1.0]), "action_std": torch.tensor([0.5, 3.0])}


def _offset_inputs(seed: int, b: int = 3, o_max: int = 3):
    """A random training batch with actions t..t+o_max+P-1, and offsets 0, 1, 3."""
    g = torch.Generator().manual_seed(seed)
    batch = {"state": torch.randn(b, S, generator=g), "actions_long": torch.randn(b, o_max + P, D, generator=g),
             "is_pad_long": torch.zeros(b, o_max + P, dtype=torch.bool)}
    return batch, torch.tensor([0, 1, 3])


def test_offset_batch_shifts_the_target_and_puts_the_committed_action_in_the_state():
    b, o_max = 3, 3
    batch, o = _offset_inputs(0)
    out = offset_batch(batch, o, stats(), P)
    for r in range(b):
        assert torch.equal(out["actions"][r], batch["actions_long"][r, o[r]:o[r] + P])
    assert torch.equal(out["state"][0], batch["state"][0])  # o = 0: the observed state
    st = stats()
    for r in (1, 2):
        raw = batch["actions_long"][r, o[r] - 1] * st["action_std"] + st["action_mean"]
        torch.testing.assert_close(out["state"][r, :D], (raw - st["state_mean"][:D]) / st["state_std"][:D])
        assert torch.equal(out["state"][r, D:], batch["state"][r, D:])  # the rest of o_t stays
    torch.testing.assert_close(action_as_state(torch.zeros(D), st), (st["action_mean"] - st["state_mean"][:D]) / 2)
    # offsets never start the chunk past the episode's end
    pad = torch.zeros(4, o_max + P, dtype=torch.bool)
    pad[:, 2:] = True
    assert draw_offsets(pad, o_max).max() <= 1


def test_delta_state_keeps_the_measured_position_and_moves_it_by_the_committed_displacement():
    batch, o = _offset_inputs(1)
    out = offset_batch(batch, o, stats(), P, state="delta")
    assert torch.equal(out["state"][0], batch["state"][0]) and torch.equal(out["state"][1], batch["state"][1])
    st = stats()
    raw = lambda a: a * st["action_std"] + st["action_mean"]  # noqa: E731
    raw_q = batch["state"][2, :D] * st["state_std"][:D] + st["state_mean"][:D]
    moved = raw_q + raw(batch["actions_long"][2, 2]) - raw(batch["actions_long"][2, 0])  # qpos_t + a_{t+2} - a_t
    torch.testing.assert_close(out["state"][2, :D], (moved - st["state_mean"][:D]) / st["state_std"][:D])
    assert torch.equal(out["state"][2, D:], batch["state"][2, D:])
    with pytest.raises(ValueError, match="action or delta"):
        offset_batch(batch, o, stats(), P, state="future")


@pytest.mark.parametrize("d", [1, 3])
def test_delta_vlash_queries_from_the_measured_state_moved_by_the_prefix(d):
    pol = ClockPolicy(P, state_dim=S, action_dim=D)
    pol.vlash_state = "delta"  # what remac_ft.runs sets from the finetune's remac.vlash_state
    strat = make_strategy("vlash", vlash=PolicyRunner(pol, identity_stats(S, D)))
    obs = {"state": np.full((2, S), 7.0, dtype=np.float32)}
    prefix = np.random.default_rng(0).normal(size=(2, P, D)).astype(np.float32)
    out = strat.propose(obs, prefix, np.array([d, d]), 4)
    np.testing.assert_allclose(pol.calls[-1]["t"], 7.0 + prefix[:, d - 1, 0] - prefix[:, 0, 0], rtol=1e-6)
    np.testing.assert_array_equal(out[:, :d], prefix[:, :d])


@pytest.mark.parametrize("d", [1, 3])
def test_vlash_queries_from_the_committed_state_and_shifts_its_chunk_by_the_delay(d):
    pol = ClockPolicy(P, state_dim=S, action_dim=D)  # chunk entry j = 100 * state[0] + j
    strat = make_strategy("vlash", vlash=PolicyRunner(pol, identity_stats(S, D)))
    obs = {"state": np.full((2, S), 7.0, dtype=np.float32)}
    prefix = np.random.default_rng(0).normal(size=(2, P, D)).astype(np.float32)
    out = strat.propose(obs, prefix, np.array([d, d]), 4)
    np.testing.assert_allclose(pol.calls[-1]["t"], prefix[:, d - 1, 0], rtol=1e-6)  # qpos := prefix row d - 1
    want = 100 * prefix[:, d - 1, 0][:, None] + np.arange(P - d)[None, :]
    np.testing.assert_allclose(out[:, d:, 0], want, rtol=1e-5)
    np.testing.assert_array_equal(out[:, :d], prefix[:, :d])
    first = strat.propose(obs, None, np.array([0, 0]), 4)  # the first chunk: no delay, no shift
    np.testing.assert_allclose(first[:, :, 0], np.tile(700 + np.arange(P), (2, 1)))


def test_vlash_refuses_kinetix():
    from remac_ft.config.loader import ConfigError, load_config

    with pytest.raises(ConfigError, match="remac.vlash_state"):
        load_config(["recipe=flow_transfer_cube", "remac.method=vlash", "remac.vlash_state=future"], command="fit")
    with pytest.raises(ConfigError, match="privileged information"):
        load_config(["recipe=flow_kinetix_h17_unicycle", "remac.method=vlash"], command="fit")


def test_fit_vlash_writes_the_adapter_and_eval_runs_it(tc_demos, tmp_path):
    from remac_ft.config.loader import load_config
    from remac_ft.remac.fit import run_fit
    from remac_ft.runs import load_run

    args = ["recipe=flow_transfer_cube", "smoke=true", f"data.dir={tc_demos}", f"run_dir={tmp_path}",
            "logger=none", "data.episodes=2", "pretrain.max_steps=4", "remac.train.max_steps=4",
            "remac.method=vlash", "remac.vlash_state=delta", "remac.q_max=3", "eval.delays=2", "eval.horizons=4",
            "task.episode_len=30", "eval.min_delay=1"]
    res = run_fit(load_config(args, command="fit"))
    saved = json.loads((tmp_path / "vlash" / "config.json").read_text())
    assert saved["remac"]["method"] == "vlash" and saved["metrics"]["steps"] == 4
    assert saved["remac"]["vlash_state"] == "delta"
    assert [c["method"] for c in res["results"]["cells"]] == ["naive", "vlash"]
    run = load_run(tmp_path)
    assert run.vlash is not None and run.remac is None and run.vlash_q_max == 3
    assert run.vlash[0].vlash_state == "delta"  # the strategy reads it from the loaded policy
    from remac_ft.deploy.server import load_served

    # serve's gate: the run's eval.vlash_from (0 here) unless vlash_from= is given
    assert load_served(str(tmp_path), "vlash").strategy.vlash_from == 0
    gated = load_served(str(tmp_path), "vlash", vlash_from=2).strategy
    assert gated.vlash_from == 2 and gated.base is not None
    # serve's floor on the told delay: the run's eval.min_delay (1, saved in its recipe) unless min_delay= is given
    assert load_served(str(tmp_path), "naive").strategy.min_delay == 1
    assert load_served(str(tmp_path), "naive", min_delay=0).strategy.min_delay == 0


def test_vlash_is_not_applicable_without_a_joint_position_in_the_state():
    from remac_ft.execution.strategies import NotApplicable

    pol = ClockPolicy(P, state_dim=1, action_dim=D)
    with pytest.raises(NotApplicable, match="joint position"):
        make_strategy("vlash", vlash=PolicyRunner(pol, identity_stats(1, D)))


def test_gated_vlash_answers_delays_below_the_gate_with_the_base():
    from remac_ft.execution.strategies import MissingPolicy

    vl = ClockPolicy(P, state_dim=S, action_dim=D)  # chunk entry j = 100 * state[0] + j
    base = ClockPolicy(P, state_dim=S, action_dim=D)
    strat = make_strategy("vlash", base=PolicyRunner(base, identity_stats(S, D)),
                          vlash=PolicyRunner(vl, identity_stats(S, D)), vlash_from=2)
    obs = {"state": np.full((3, S), 7.0, dtype=np.float32)}
    prefix = np.random.default_rng(0).normal(size=(3, P, D)).astype(np.float32)
    out = strat.propose(obs, prefix, np.array([0, 1, 3]), 4)
    # d = 0, 1 (below the gate): the base's chunk from the measured state, unshifted
    np.testing.assert_allclose(base.calls[-1]["t"], [7.0, 7.0])
    np.testing.assert_allclose(out[:2, :, 0], np.tile(700 + np.arange(P), (2, 1)))
    # d = 3: VLASH's, from the committed state and shifted by d
    np.testing.assert_allclose(vl.calls[-1]["t"], prefix[2:, 2, 0], rtol=1e-6)
    np.testing.assert_allclose(out[2, 3:, 0], 100 * prefix[2, 2, 0] + np.arange(P - 3), rtol=1e-5)
    np.testing.assert_array_equal(out[2, :3], prefix[2, :3])
    n = len(vl.calls)
    strat.propose(obs, None, np.array([0, 0, 0]), 4)  # the first chunk is d = 0: the base's
    assert len(vl.calls) == n
    with pytest.raises(MissingPolicy, match="base policy"):
        make_strategy("vlash", vlash=PolicyRunner(vl, identity_stats(S, D)), vlash_from=2)


def test_vlash_from_is_checked():
    from remac_ft.config.loader import ConfigError, load_config

    with pytest.raises(ConfigError, match="eval.vlash_from"):
        load_config(["recipe=flow_transfer_cube", "eval.vlash_from=-1"], command="eval")


def test_below_the_gate_the_chunks_are_naives_draw_for_draw():
    """A gated VLASH below its gate is the base sampled as naive async samples it: the same
    noise stream from the same seed, so the same chunks (a stochastic flow policy)."""
    from remac_ft.policies import FlowConfig, FlowPolicy, ShapeMeta

    def flow(seed):
        torch.manual_seed(seed)
        return FlowPolicy(FlowConfig(chunk_size=P, dim=16, num_heads=2, num_layers=1, num_steps=3),
                          ShapeMeta(state_dim=S, action_dim=D)).eval()

    base, vl = PolicyRunner(flow(0), identity_stats(S, D)), PolicyRunner(flow(1), identity_stats(S, D))
    naive = make_strategy("naive", base)
    gated = make_strategy("vlash", base, vlash=vl, vlash_from=2)
    obs = {"state": np.random.default_rng(1).normal(size=(4, S)).astype(np.float32)}
    prefix = np.random.default_rng(2).normal(size=(4, P, D)).astype(np.float32)
    naive.reset(5)
    gated.reset(5)
    for prev in (None, prefix, prefix):  # the first chunk, then two queries at d = 1
        np.testing.assert_array_equal(gated.propose(obs, prev, np.ones(4, dtype=int), 4),
                                      naive.propose(obs, prev, np.ones(4, dtype=int), 4))
    ungated = make_strategy("vlash", base, vlash=vl)
    ungated.reset(5)
    naive.reset(5)
    assert not np.allclose(ungated.propose(obs, prefix, np.ones(4, dtype=int), 4)[:, 1:],
                           naive.propose(obs, prefix, np.ones(4, dtype=int), 4)[:, 1:])
