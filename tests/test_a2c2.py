"""A2C2: the correction head, its training target, its per-step application in the
executor (latest observation, chunk index) and its training through `remac-ft fit`."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from remac_ft.a2c2.head import A2C2Head, index_features
from remac_ft.a2c2.runner import HeadRunner
from remac_ft.a2c2.train import A2C2Module, a2c2_targets, draw_index
from remac_ft.execution.executor import run_episodes
from remac_ft.execution.strategies import MissingPolicy, make_strategy
from remac_ft.execution.toy import ClockEnv, ClockPolicy, identity_stats
from remac_ft.policies.runner import PolicyRunner

P = 8


def clock_runner():
    pol = ClockPolicy(P)
    return PolicyRunner(pol, identity_stats(1, 2))


def random_head(seed=0):
    torch.manual_seed(seed)
    head = A2C2Head(1, 2, P, hidden=(16, 16))
    with torch.no_grad():
        head.out.weight.normal_(0, 0.5)
        head.out.bias.normal_(0, 0.5)
    return head.eval()


def test_untrained_head_is_the_identity_and_index_features():
    head = A2C2Head(3, 2, P)
    s, a = torch.randn(5, 3), torch.randn(5, 2)
    assert torch.equal(head.correct(s, a, torch.arange(5)), a)  # zero-initialised last layer
    f = index_features(torch.tensor([0, 2, 4]), P)
    torch.testing.assert_close(f, torch.tensor([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]]), atol=1e-6, rtol=0)
    assert sum(p.numel() for p in head.parameters()) == (3 + 2 + 2) * 256 + 256 + 256 * 512 + 512 + 512 * 2 + 2


@pytest.mark.parametrize("h,d", [(4, 2), (3, 3), (5, 0)])
def test_every_executed_action_is_corrected_from_the_latest_observation(h, d):
    """ClockPolicy's entry j of the chunk queried at t_k is 100 t_k + j and ClockEnv's state is
    the step: the executed action at step t must be head.correct(o_t, base action, j)."""
    head = random_head()
    env = ClockEnv()
    strat = make_strategy("a2c2", clock_runner(), heads={"base": HeadRunner(head, identity_stats(1, 2))})
    logs = run_episodes(env, strat, [0], horizon=h, delay=d, episode_len=20)
    naive_env = ClockEnv()
    run_episodes(naive_env, make_strategy("naive", clock_runner()), [0], horizon=h, delay=d, episode_len=20)
    base = naive_env.actions[:, 0, 0]  # 100 t_k + j: the planned action behind every step
    t = torch.arange(20, dtype=torch.float32)[:, None]
    j = torch.as_tensor(base % 100).long()
    with torch.no_grad():
        want = head.correct(t, torch.as_tensor(naive_env.actions[:, 0], dtype=torch.float32), j).numpy()
    np.testing.assert_allclose(env.actions[:, 0], want, rtol=1e-5, atol=1e-4)
    assert not np.allclose(env.actions[:, 0], naive_env.actions[:, 0])  # the head changed the actions
    np.testing.assert_allclose(np.stack(logs[0].actions), want, rtol=1e-5, atol=1e-4)  # logged as commanded
    if d:  # the d stale actions of the previous chunk carry their own indices h..h+d-1
        assert list(j[h:h + d]) == list(range(h, h + d))


def test_a_non_finite_correction_runs_the_planned_action_and_is_counted():
    """The simulated executor never executes a NaN correction (as the robot's tick loop):
    the planned action runs instead and the step is counted in the episode's metrics."""
    from remac_ft.execution.metrics import aggregate, episode_metrics

    class NanHead(HeadRunner):
        def correct(self, obs, actions, index):
            out = super().correct(obs, actions, index)
            out[np.asarray(index) % 3 == 1] = np.nan  # every third chunk position
            return out

    env = ClockEnv()
    logs = run_episodes(env, make_strategy("a2c2", clock_runner(), heads={"base": NanHead(random_head(), identity_stats(1, 2))}),
                        [0], horizon=4, delay=2, episode_len=20)
    naive_env = ClockEnv()
    run_episodes(naive_env, make_strategy("naive", clock_runner()), [0], horizon=4, delay=2, episode_len=20)
    j = naive_env.actions[:, 0, 0] % 100
    bad = j % 3 == 1
    assert bad.any() and (~bad).any()
    assert np.isfinite(env.actions).all()
    np.testing.assert_allclose(env.actions[bad, 0], naive_env.actions[bad, 0])  # planned actions ran
    assert not np.allclose(env.actions[~bad, 0], naive_env.actions[~bad, 0])  # the others corrected
    assert logs[0].correct_fallbacks == int(bad.sum())
    assert aggregate([episode_metrics(logs[0])])["correct_fallbacks"] == int(bad.sum())


def test_a2c2_methods_need_their_head():
    with pytest.raises(MissingPolicy, match="remac.method=a2c2 a2c2.on=remac"):
        make_strategy("remac+a2c2", clock_runner(), clock_runner(), heads={"base": object()})
    with pytest.raises(MissingPolicy, match="remac.method=a2c2"):
        make_strategy("a2c2", clock_runner())


def test_training_target_is_demo_minus_the_policy_chunk_at_the_latest_observation():
    b = 6
    batch = {"state": torch.randn(b, 1), "actions": torch.randn(b, P, 2),
             "states_along": torch.randn(b, P, 1), "is_pad": torch.zeros(b, P, dtype=torch.bool),
             "index": torch.arange(b)}
    batch["is_pad"][:, 5:] = True  # only positions 0..4 are real
    g = torch.Generator().manual_seed(0)
    k = draw_index(batch["is_pad"], g)
    assert k.max() <= 4 and k.min() >= 0
    chunks = torch.randn(b, P, 2)
    state, base_a, target = a2c2_targets(batch, chunks, k)
    r = torch.arange(b)
    assert torch.equal(state, batch["states_along"][r, k]) and torch.equal(base_a, chunks[r, k])
    assert torch.equal(target, batch["actions"][r, k] - chunks[r, k])
    # the module's chunks are the frozen policy's, from the start observation (ClockPolicy: 100 s + j)
    mod = A2C2Module(A2C2Head(1, 2, P, (8,)), ClockPolicy(P), None, 10)
    out = mod.policy_chunks(batch)
    torch.testing.assert_close(out[:, 3, 0], 100 * batch["state"][:, 0] + 3)
    assert set(mod.cache) == set(range(b))


def test_state_noise_reaches_the_head_in_training_steps_only():
    """a2c2.state_noise perturbs the state the head sees in training (bounding its state
    feedback) and never the validation loss's: recorded at the head's input."""
    b = 64
    batch = {"state": torch.randn(b, 1), "actions": torch.randn(b, P, 2),
             "states_along": torch.randn(b, P, 1), "is_pad": torch.zeros(b, P, dtype=torch.bool),
             "index": torch.arange(b)}
    seen = []
    for noise in (0.0, 0.5):
        mod = A2C2Module(A2C2Head(1, 2, P, (8,)), ClockPolicy(P), None, 10, state_noise=noise)
        mod.log = lambda *a, **k: None
        mod.head.register_forward_hook(lambda m, inp, out: seen.append(inp[0].clone()))
        torch.manual_seed(0)
        mod.training_step(batch, 0)
        train_in = seen.pop()
        torch.manual_seed(0)
        mod.validation_step(batch, 0)
        val_in = seen.pop()
        torch.manual_seed(0)
        k = draw_index(batch["is_pad"])
        clean = batch["states_along"][torch.arange(b), k]
        assert torch.equal(val_in, clean)
        if noise == 0:
            assert torch.equal(train_in, clean)
        else:  # noise of about the configured std, not a copy of the clean state
            assert 0.35 < (train_in - clean).std().item() < 0.65
    from remac_ft.config.errors import ConfigError
    from remac_ft.config.loader import load_config

    with pytest.raises(ConfigError, match="a2c2.state_noise"):
        load_config(["recipe=flow_transfer_cube", "a2c2.state_noise=-1"], command="fit")


def test_fit_trains_the_head_beside_the_run_and_eval_runs_a2c2(tc_demos, tmp_path):
    from remac_ft.config.loader import load_config
    from remac_ft.remac.fit import run_fit
    from remac_ft.runs import load_run

    args = ["recipe=flow_transfer_cube", "smoke=true", f"data.dir={tc_demos}", f"run_dir={tmp_path}",
            "logger=none", "data.episodes=2", "pretrain.max_steps=4", "a2c2.train.max_steps=25",
            "a2c2.train.optim.lr=1e-2", "a2c2.train.optim.warmup_steps=1", "remac.method=a2c2",
            "eval.delays=2", "eval.horizons=4", "task.episode_len=30"]
    res = run_fit(load_config(args, command="fit"))
    saved = json.loads((tmp_path / "a2c2" / "base" / "config.json").read_text())
    assert saved["kind"] == "a2c2" and saved["on"] == "base" and saved["metrics"]["steps"] == 25
    assert [c["method"] for c in res["results"]["cells"]] == ["naive", "a2c2"]
    run = load_run(tmp_path)
    head = run.a2c2["base"][0]
    assert head.out.weight.abs().sum() > 0  # trained: no longer the identity
    # a head never meets a policy it was not trained on
    from safetensors.torch import load_file, save_file

    from remac_ft.checkpoint import CheckpointError

    f = tmp_path / "base" / "model.safetensors"
    sd = load_file(str(f))
    k = next(iter(sd))
    sd[k] = sd[k] + 0.01
    save_file(sd, str(f))
    with pytest.raises(CheckpointError, match="retrain the head"):
        load_run(tmp_path)


def test_realtime_runner_corrects_every_tick_from_that_ticks_observation():
    from remac_ft.execution.realtime import RealtimeRunner
    from remac_ft.execution.toy import TickRobot

    head = random_head(1)
    robot = TickRobot()  # state = actions sent so far = the tick
    strat = make_strategy("a2c2", clock_runner(), heads={"base": HeadRunner(head, identity_stats(1, 2))})
    log = RealtimeRunner(robot, strat, horizon=4, injected_latency=0.03).run(30)
    assert log.starved == 0 and len(robot.sent) == 30
    for t, (a, cid) in enumerate(zip(robot.sent, log.chunk_ids)):
        q = log.queries[cid]["tick"]  # ClockPolicy: entry j of the chunk queried at tick q is 100 q + j
        j = t - q
        base = torch.full((1, 2), 100.0 * q + j)
        with torch.no_grad():
            want = head.correct(torch.tensor([[float(t)]]), base, torch.tensor([j])).numpy()[0]
        np.testing.assert_allclose(a, want, rtol=1e-5, atol=1e-4)


def test_serve_refuses_a2c2_and_says_where_the_head_runs(tmp_path, capsys):
    from remac_ft.cli import main

    assert main(["serve", f"ckpt={tmp_path}", "method=remac+a2c2"]) == 2
    err = capsys.readouterr().err
    assert "beside the control loop" in err and "method=remac" in err and "remac-ft robot method=remac+a2c2" in err


def test_policy_chunks_travel_with_the_checkpoint():
    b = 4
    batch = {"state": torch.randn(b, 1), "index": torch.arange(10, 10 + b)}
    mod = A2C2Module(A2C2Head(1, 2, P, (8,)), ClockPolicy(P, noise=1.0), None, 10)
    first = mod.policy_chunks(batch)
    ckpt = {}
    mod.on_save_checkpoint(ckpt)
    again = A2C2Module(A2C2Head(1, 2, P, (8,)), ClockPolicy(P, noise=1.0), None, 10, seed=5)
    again.on_load_checkpoint(ckpt)
    assert torch.equal(again.policy_chunks(batch), first)  # not redrawn (another seed would differ)


@pytest.mark.parametrize("d,h", [(2, 4), (3, 5)])
def test_replayed_delays_correct_every_action_as_the_fixed_model_does(tmp_path, d, h):
    """A constant recorded trace replays the fixed-delay schedule (issue 29); the A2C2
    correction must then give the same executed actions on both paths."""
    from test_delay_estimate import _trace_file

    head = HeadRunner(random_head(2), identity_stats(1, 2))
    trace = _trace_file(tmp_path, [(s, [d] * 5, d) for s in (11, 12)], margin=0)
    out = {}
    for model in ("fixed", "replay"):
        env = ClockEnv()
        run_episodes(env, make_strategy("a2c2", clock_runner(), heads={"base": head}), [11, 12], horizon=h,
                     delay=d, episode_len=30, delay_model=model, trace=trace if model == "replay" else None)
        out[model] = env.actions
    naive = ClockEnv()
    run_episodes(naive, make_strategy("naive", clock_runner()), [11, 12], horizon=h, delay=d, episode_len=30)
    np.testing.assert_allclose(out["replay"], out["fixed"], rtol=1e-6)
    assert not np.allclose(out["replay"], naive.actions)  # the correction was applied


def test_remac_a2c2_true_trains_the_head_on_the_finetune_it_just_made(tc_demos, tmp_path):
    from remac_ft.config.loader import ConfigError, load_config
    from remac_ft.remac.fit import run_fit

    args = ["recipe=flow_transfer_cube", "smoke=true", f"data.dir={tc_demos}", f"run_dir={tmp_path}",
            "logger=none", "data.episodes=2", "pretrain.max_steps=4", "remac.train.max_steps=3",
            "a2c2.train.max_steps=3", "remac.a2c2=true", "eval.delays=2", "eval.horizons=4", "task.episode_len=20"]
    res = run_fit(load_config(args, command="fit"))
    assert [c["method"] for c in res["results"]["cells"]] == ["naive", "remac", "remac+a2c2"]
    assert json.loads((tmp_path / "a2c2" / "remac" / "config.json").read_text())["on"] == "remac"
    with pytest.raises(ConfigError, match="remac.a2c2=true"):
        load_config(["recipe=flow_transfer_cube", "remac.method=vlash", "remac.a2c2=true"], command="fit")
