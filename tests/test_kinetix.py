"""Kinetix: the batched task adapter, PPO checkpoint/resume, demonstrations, the harness.

Tiny on purpose: one level at batch size 2 (one compiled physics step shared by every
test; compiling it dominates the time), a 16-wide PPO, a few steps each.
"""

import json

import numpy as np
import pytest

pytest.importorskip("kinetix", reason='needs the kinetix extra: pip install -e ".[kinetix]"')

import jax  # noqa: E402

from remac_ft.cli import main  # noqa: E402
from remac_ft.kinetix.env import ACTION_NOISE_STD, VectorKinetixEnv, get_level  # noqa: E402
from remac_ft.kinetix.levels import NOT_SHIPPED, RTC_LEVELS, SHIPPED_RTC_LEVELS, level_file  # noqa: E402

LEVEL = "h17_unicycle"
N = 2


def _actions(rng, steps, n, dim):
    return rng.uniform(-1, 1, size=(steps, n, dim)).astype(np.float32)


def test_levels_listed_against_rtc():
    assert len(RTC_LEVELS) == 12
    assert set(SHIPPED_RTC_LEVELS) | set(NOT_SHIPPED) == set(RTC_LEVELS)
    for name in SHIPPED_RTC_LEVELS:
        assert level_file(name).parent.name == "l"
    with pytest.raises(ValueError, match="not in kinetix-env"):
        level_file("catapult")


def test_adapter_shapes_and_noise():
    lv = get_level(LEVEL)
    env = VectorKinetixEnv(N, LEVEL)
    obs = env.reset([11, 12])
    assert obs["state"].shape == (N, lv.obs_dim) and obs["state"].dtype == np.float32
    assert lv.action_dim == 6
    obs, rew, succ = env.step(np.zeros((N, lv.action_dim)))
    assert obs["state"].shape == (N, lv.obs_dim) and rew.shape == (N,) and succ.dtype == bool
    with pytest.raises(ValueError, match="actions must be"):
        env.step(np.zeros((N, 3)))

    # the noise is N(0, std) added to the executed action: stepping with noise std from key k
    # equals stepping noise-free with action + std * normal(k's noise stream)
    states, o = lv.initial(N)
    keys = np.stack([np.asarray(jax.random.PRNGKey(s), np.uint32) for s in (1, 2)])
    a = np.full((N, lv.action_dim), 0.3, np.float32)
    frozen = np.zeros(N, bool)
    _, s_noisy, o_noisy, *_ = lv.step(keys, states, o, a, frozen, ACTION_NOISE_STD)
    eps = np.stack([np.asarray(jax.random.normal(jax.random.split(k, 3)[1], (lv.action_dim,))) for k in keys])
    _, s_manual, o_manual, *_ = lv.step(keys, states, o, a + ACTION_NOISE_STD * eps, frozen, 0.0)
    _, s_clean, o_clean, *_ = lv.step(keys, states, o, a, frozen, 0.0)
    np.testing.assert_allclose(np.asarray(o_noisy), np.asarray(o_manual), atol=1e-5)
    assert not np.allclose(np.asarray(o_noisy), np.asarray(o_clean))
    # the noise stream's draws have the intended spread
    draws = np.asarray(jax.random.normal(jax.random.PRNGKey(0), (4000,))) * ACTION_NOISE_STD
    assert abs(draws.std() - ACTION_NOISE_STD) < 0.01


def test_batched_equals_single_and_frozen_after_done():
    lv = get_level(LEVEL)
    acts = _actions(np.random.default_rng(0), 6, N, lv.action_dim)
    both = VectorKinetixEnv(N, LEVEL, noise_std=ACTION_NOISE_STD)
    both.reset([5, 6])
    rows = [both.step(a)[0]["state"] for a in acts]
    for i, seed in enumerate((5, 6)):
        one = VectorKinetixEnv(N, LEVEL, noise_std=ACTION_NOISE_STD)
        one.reset([seed])
        single = [one.step(a[i:i + 1])[0]["state"][0] for a in acts]
        np.testing.assert_array_equal(np.stack(single), np.stack([r[i] for r in rows]))
    # a masked-out episode keeps its observation
    before = rows[-1]
    obs, rew, _ = both.step(acts[0], mask=np.array([True, False]))
    np.testing.assert_array_equal(obs["state"][1], before[1])
    assert rew[1] == 0.0


@pytest.fixture(scope="module")
def experts(tmp_path_factory):
    from remac_ft.kinetix.ppo import PPOConfig, PPOTrainer

    root = tmp_path_factory.mktemp("experts")
    dirs = {}
    for seed in (0, 1):
        cfg = PPOConfig(level=LEVEL, seed=seed, total_steps=2 * N * 8, num_envs=N, num_steps=8, num_minibatches=2,
                        num_epochs=1, width=16, ckpt_every=1)
        PPOTrainer(cfg, root / f"seed_{seed}").train(log=lambda *_: None)
        dirs[seed] = root / f"seed_{seed}"
    return dirs


def test_expert_checkpoint_resumes_identically(tmp_path, experts):
    from remac_ft.kinetix.ppo import ExpertError, PPOConfig, PPOTrainer

    kw = dict(level=LEVEL, seed=0, num_envs=N, num_steps=8, num_minibatches=2, num_epochs=1, width=16, ckpt_every=1)
    # the fixture's seed-0 expert ran 2 updates straight; here 1 update, stop, resume, 1 more
    PPOTrainer(PPOConfig(total_steps=N * 8, **kw), tmp_path / "r").train(log=lambda *_: None)
    with pytest.raises(ExpertError, match="resume=true"):
        PPOTrainer(PPOConfig(total_steps=2 * N * 8, **kw), tmp_path / "r")
    with pytest.raises(ExpertError, match="other settings"):
        PPOTrainer(PPOConfig(total_steps=2 * N * 8, **{**kw, "lr": 1e-3}), tmp_path / "r", resume=True)
    resumed = PPOTrainer(PPOConfig(total_steps=2 * N * 8, **kw), tmp_path / "r", resume=True)
    assert resumed.update == 1
    resumed.train(log=lambda *_: None)
    straight = PPOTrainer(PPOConfig(total_steps=2 * N * 8, **kw), experts[0], resume=True)
    a, b = jax.tree_util.tree_leaves(resumed.state), jax.tree_util.tree_leaves(straight.state)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    lines = [json.loads(ln) for ln in (tmp_path / "r" / "metrics.jsonl").read_text().splitlines()]
    assert [m["update"] for m in lines] == [1, 2]


def test_demos_record_the_expert_seed(tmp_path, experts):
    from remac_ft.data.episodes import episode_files, read_episode
    from remac_ft.kinetix.demos import record_demos
    from remac_ft.kinetix.ppo import ExpertError
    from remac_ft.seeds import data_seed

    lv = get_level(LEVEL)
    m = record_demos(LEVEL, experts, tmp_path / "d", 3, seed=4, min_solve_rate=0.0, num_envs=N)
    assert {c["expert_seed"] for c in m["checkpoints"]} == {0, 1}
    files = episode_files(tmp_path / "d")
    assert len(files) == 3
    for k, f in enumerate(files):
        ep = read_episode(f)
        assert ep.attrs["expert_seed"] in (0, 1)
        assert (experts[ep.attrs["expert_seed"]] / "policies" / ep.attrs["expert_checkpoint"]).exists()
        assert ep.attrs["seed"] == data_seed(4, k) and ep.attrs["obs_mode"] == "symbolic"
        assert ep.action.shape[1] == lv.action_dim and ep.env_state.shape == (len(ep), lv.obs_dim)
        assert np.all(ep.action[:, :4] >= -1) and np.all(ep.action[:, 4:] >= 0) and np.all(ep.action <= 1)
    # the same seeds give the same episodes (the choice of expert included)
    record_demos(LEVEL, experts, tmp_path / "e", 3, seed=4, min_solve_rate=0.0, num_envs=N)
    for f, g in zip(files, episode_files(tmp_path / "e")):
        a, b = read_episode(f), read_episode(g)
        assert a.attrs["expert_checkpoint"] == b.attrs["expert_checkpoint"]
        np.testing.assert_array_equal(a.action, b.action)
    with pytest.raises(ExpertError, match="no expert checkpoint reaches"):
        record_demos(LEVEL, experts, tmp_path / "x", 1, min_solve_rate=1.1, num_envs=N)


def test_data_info_counts_a_kinetix_recording(tmp_path, experts, capsys):
    """`data info` on Kinetix demos gives the real counts, not the ALOHA manifest's tried/kept (0/0)."""
    from remac_ft.data.episodes import episode_files, read_episode
    from remac_ft.kinetix.demos import record_demos

    record_demos(LEVEL, experts, tmp_path / "d", 3, seed=4, min_solve_rate=0.0, num_envs=N)
    solved = sum(bool(read_episode(f).attrs["solved"]) for f in episode_files(tmp_path / "d"))
    assert main(["data", "info", f"path={tmp_path / 'd'}", f"task=kinetix_{LEVEL}", "obs=symbolic"]) == 0
    out = capsys.readouterr().out
    assert "tried 0" not in out and "kept 0" not in out
    assert f"Kinetix level {LEVEL}: 3 episodes, all kept (solved {solved} of 3)" in out
    assert "expert checkpoints from seeds [0, 1]" in out
    # asked without the task, the statistics line says which task the episodes record
    assert main(["data", "info", f"path={tmp_path / 'd'}"]) == 0
    out = capsys.readouterr().out
    assert f"its episodes record task=kinetix_{LEVEL}: pass task.name=kinetix_{LEVEL} task.obs=symbolic" in out


def test_harness_runs_on_kinetix():
    from remac_ft.execution.executor import run_episodes
    from remac_ft.execution.metrics import episode_metrics
    from remac_ft.execution.strategies import make_strategy
    from remac_ft.execution.toy import ClockPolicy, identity_stats
    from remac_ft.policies.runner import PolicyRunner

    lv = get_level(LEVEL)
    runner = PolicyRunner(ClockPolicy(8, lv.obs_dim, lv.action_dim, clock=0.0), identity_stats(lv.obs_dim, lv.action_dim))
    env = VectorKinetixEnv(N, LEVEL)
    logs = run_episodes(env, make_strategy("naive", runner), [21, 22], horizon=4, delay=2, episode_len=6,
                        action_noise_std=ACTION_NOISE_STD)
    assert [len(log.actions) for log in logs] == [6, 6]
    assert all(episode_metrics(log)["steps"] == 6 for log in logs)


def test_cli_config_errors(capsys):
    assert main(["kinetix", "train-expert", "level=no_such_level", "seed=0"]) == 2
    assert "unknown Kinetix level" in capsys.readouterr().err
    assert main(["kinetix", "train-expert", "level=catapult"]) == 2
    assert "not in kinetix-env" in capsys.readouterr().err
    assert main(["kinetix", "train-expert", f"level={LEVEL}", "stepz=5"]) == 2
    assert "did you mean steps" in capsys.readouterr().err
    assert main(["validate", "recipe=flow_kinetix_h17_unicycle", "obs=state"]) == 2
    assert "symbolic" in capsys.readouterr().err
    assert main(["validate", "recipe=flow_transfer_cube", "obs=symbolic"]) == 2
    assert main(["kinetix", "levels"]) == 0
    assert "catcher_v3" in capsys.readouterr().out
