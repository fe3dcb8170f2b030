"""Training-time RTC with VLASH's input (``remac.method=ttrtc remac.state_input=committed``):
the state a training example and a query carry for d > 0 is the one the committed prefix ends
in, d = 0 keeps the measured one, and the config refuses it where it has no meaning."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from remac_ft.config.loader import ConfigError, load_config
from remac_ft.execution.strategies import make_strategy
from remac_ft.execution.toy import ClockPolicy, identity_stats
from remac_ft.policies import FlowConfig, FlowPolicy, ShapeMeta
from remac_ft.policies.runner import PolicyRunner
from remac_ft.remac.ttrtc import ttrtc_loss
from remac_ft.vlash.offsets import action_as_state

S, D, P = 5, 2, 8


def stats():
    return {"state_mean": torch.arange(S).float(), "state_std": torch.full((S,), 2.0),
            "action_mean": torch.tensor([1.0, -1.0]), "action_std": torch.tensor([0.5, 3.0])}


def _policy():
    torch.manual_seed(0)
    p = FlowPolicy(FlowConfig(chunk_size=P, dim=16, num_heads=2, num_layers=1, num_steps=2),
                   ShapeMeta(state_dim=S, action_dim=D))
    p.enable_prefix_time()
    return p


@pytest.mark.parametrize("mode", ["committed", "delta"])
def test_training_state_is_the_committed_prefix_end_for_d_above_zero(mode, monkeypatch):
    pol = _policy()
    g = torch.Generator().manual_seed(0)
    batch = {"state": torch.randn(3, S, generator=g), "actions": torch.randn(3, P, D, generator=g),
             "is_pad": torch.zeros(3, P, dtype=torch.bool)}
    seen = {}
    orig = pol.training_terms

    def spy(obs, actions, **kw):
        seen["state"], seen["delay"] = obs["state"].clone(), kw["delay"]
        return orig(obs, actions, **kw)

    monkeypatch.setattr(pol, "training_terms", spy)
    d = torch.tensor([0, 1, 3])
    loss, _ = ttrtc_loss(pol, batch, 0, 3, delays=d, state_input=mode, stats=stats())
    assert torch.isfinite(loss)
    st = seen["state"]
    assert torch.equal(st[0], batch["state"][0])  # d = 0: the measured state
    for r, k in ((1, 0), (2, 2)):  # d = 1, 3: the prefix's last committed row k = d - 1
        if mode == "committed":
            want = action_as_state(batch["actions"][r, k], stats())
        else:
            want = batch["state"][r, :D] + (batch["actions"][r, k] - batch["actions"][r, 0]) \
                * stats()["action_std"] / stats()["state_std"][:D]
        torch.testing.assert_close(st[r, :D], want)
        assert torch.equal(st[r, D:], batch["state"][r, D:])  # the rest of the observation stays
    # measured (the default) leaves the state alone, and committed without stats is refused
    ttrtc_loss(pol, batch, 0, 3, delays=d)
    assert torch.equal(seen["state"], batch["state"])
    with pytest.raises(ValueError, match="stats"):
        ttrtc_loss(pol, batch, 0, 3, delays=d, state_input=mode)


def test_ttrtc_queries_from_the_committed_state_per_episode_delay():
    pol = ClockPolicy(P, state_dim=S, action_dim=D)
    pol.state_input = "committed"  # what remac_ft.runs sets from the finetune's remac.state_input
    strat = make_strategy("ttrtc", ttrtc=PolicyRunner(pol, identity_stats(S, D)))
    obs = {"state": np.full((3, S), 7.0, dtype=np.float32)}
    prefix = np.random.default_rng(0).normal(size=(3, P, D)).astype(np.float32)
    strat.propose(obs, prefix, np.array([0, 1, 3]), 4)
    t = pol.calls[-1]["t"]
    np.testing.assert_allclose(t, [7.0, prefix[1, 0, 0], prefix[2, 2, 0]], rtol=1e-6)
    assert obs["state"][1, 0] == 7.0  # the caller's observation is not modified
    pol.state_input = "measured"
    strat.propose(obs, prefix, np.array([0, 1, 3]), 4)
    np.testing.assert_allclose(pol.calls[-1]["t"], [7.0, 7.0, 7.0])


def test_state_input_is_refused_where_it_has_no_meaning():
    with pytest.raises(ConfigError, match="remac.state_input"):
        load_config(["recipe=flow_transfer_cube", "remac.method=ttrtc", "remac.state_input=future"], command="fit")
    with pytest.raises(ConfigError, match="remac.method=ttrtc"):
        load_config(["recipe=flow_transfer_cube", "remac.state_input=committed"], command="fit")
    with pytest.raises(ConfigError, match="motor command"):
        load_config(["recipe=flow_kinetix_h17_unicycle", "remac.method=ttrtc", "remac.state_input=committed"],
                    command="fit")


def test_fit_ttrtc_committed_saves_the_input_and_eval_runs_it(tc_demos, tmp_path):
    from remac_ft.remac.fit import run_fit
    from remac_ft.runs import load_run

    args = ["recipe=flow_transfer_cube", "smoke=true", f"data.dir={tc_demos}", f"run_dir={tmp_path}",
            "logger=none", "data.episodes=2", "pretrain.max_steps=4", "remac.train.max_steps=4",
            "remac.method=ttrtc", "remac.state_input=committed", "remac.q_max=3", "eval.delays=2",
            "eval.horizons=4", "task.episode_len=30"]
    res = run_fit(load_config(args, command="fit"))
    saved = json.loads((tmp_path / "ttrtc" / "config.json").read_text())
    assert saved["remac"]["state_input"] == "committed"
    assert [c["method"] for c in res["results"]["cells"]] == ["naive", "ttrtc"]
    assert load_run(tmp_path).ttrtc[0].state_input == "committed"
