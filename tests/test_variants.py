"""Delay-sensitive task variants: multimodal demonstrators, collection noise, the moving
platform, strategy labels, seeding and the bad-input errors (remac_ft.variants)."""

from __future__ import annotations

import numpy as np
import pytest

from remac_ft.cli import main
from remac_ft.data.episodes import episode_files, read_episode
from remac_ft.data.generate import GenerateSpec, generate, record_episode
from remac_ft.variants.catalog import STRATEGIES, pick_strategy
from remac_ft.variants.conveyor import platform_path

# (task, strategy) -> data seeds its recorded (joint-space) replay succeeds on
SUCCEEDS = {
    ("transfer_cube_moving", "ref"): [1],
    ("transfer_cube_moving", "high"): [2],
    ("transfer_cube_moving", "near"): [1],
    ("transfer_cube_moving", "quick"): [3],
    ("insertion", "ref"): [0],
    ("insertion", "high"): [1],
    ("insertion", "far"): [3],
}


def test_every_strategy_is_covered():
    listed = {(t, s) for t in ("transfer_cube_moving", "insertion") for s in STRATEGIES[t]}
    assert listed == set(SUCCEEDS)


@pytest.mark.parametrize("task,strategy", sorted(SUCCEEDS))
def test_each_strategy_succeeds_on_its_own(task, strategy):
    spec = GenerateSpec(task=task, strategies=(strategy,))
    for seed in SUCCEEDS[task, strategy]:
        ep, _, replay_max = record_episode(spec, seed)
        assert ep.attrs["strategy"] == strategy
        assert replay_max == 4, (task, strategy, seed)


def test_strategies_are_distinct_modes():
    # the same placement, different strategies: the right arm's path differs mid-episode
    acts = {s: record_episode(GenerateSpec(task="transfer_cube", strategies=(s,)), 1)[0].action
            for s in ("ref", "high", "quick")}
    for a, b in (("ref", "high"), ("ref", "quick"), ("high", "quick")):
        assert np.abs(acts[a][150:300, 7:13] - acts[b][150:300, 7:13]).max() > 0.1, (a, b)


def test_ref_strategy_on_the_resting_cube_is_acts_plan():
    from remac_ft.data.scripted import TransferCubePolicy
    from remac_ft.envs.aloha import AlohaEnv
    from remac_ft.variants.demonstrators import make_demonstrator

    env = AlohaEnv("transfer_cube", "state", end_effector=True)
    out = []
    for pol in (TransferCubePolicy(), make_demonstrator("transfer_cube", "ref")):
        obs, _ = env.reset(3)
        acts = []
        for _ in range(400):
            acts.append(pol(obs))
            obs, *_ = env.step(acts[-1])
        out.append(np.stack(acts))
    np.testing.assert_allclose(out[0], out[1], atol=1e-12)


def test_collection_noise_perturbs_execution_not_the_labels():
    clean, _, _ = record_episode(GenerateSpec(task="transfer_cube", strategies=("ref",)), 0)
    noisy, _, _ = record_episode(GenerateSpec(task="transfer_cube", strategies=("ref",), action_noise_std=0.02), 0)
    again, _, _ = record_episode(GenerateSpec(task="transfer_cube", strategies=("ref",), action_noise_std=0.02), 0)
    np.testing.assert_array_equal(clean.action, noisy.action)  # the label is the clean command
    # the executed (noisy) commands moved the arm off the clean replay's path ...
    dev = np.abs(noisy.qpos[1:, :6] - clean.qpos[1:, :6])
    assert dev.mean() > 2e-3 and dev.max() > 0.01
    # ... by a seeded draw: the same seed, the same noise
    np.testing.assert_array_equal(noisy.qpos, again.qpos)
    assert noisy.attrs["action_noise_std"] == pytest.approx(0.02)


def test_moving_platform_moves_the_cube_until_reached():
    from gym_aloha.constants import START_ARM_POSE

    from remac_ft.envs.aloha import AlohaEnv

    hold = np.concatenate([START_ARM_POSE[:6], [0.0], START_ARM_POSE[8:14], [0.0]])
    start_poses = {}
    for task in ("transfer_cube", "transfer_cube_moving"):
        env = AlohaEnv(task, "state")
        obs, _ = env.reset(5)
        xy0 = obs["env_state"][:2].copy()
        for _ in range(60):
            obs, *_ = env.step(hold)
        start_poses[task] = (xy0, obs)
    xy0, obs = start_poses["transfer_cube_moving"]
    assert np.linalg.norm(obs["env_state"][:2] - xy0) > 0.02  # it moved more than 2 cm in 1.2 s
    assert obs["env_state"].shape == (10,) and np.linalg.norm(obs["env_state"][7:9]) > 0.01  # velocity seen
    xy0, obs = start_poses["transfer_cube"]
    assert np.linalg.norm(obs["env_state"][:2] - xy0) < 2e-3  # the original task's cube rests
    # the path is fixed by the seed and differs between seeds
    a, b, c = (platform_path(s, [0.1, 0.5], 200) for s in (5, 5, 6))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.01
    # the demonstrator intercepts it: after the pick the platform has let go
    ep, _, replay_max = record_episode(GenerateSpec(task="transfer_cube_moving", strategies=("ref",)), 0)
    assert replay_max == 4 and np.linalg.norm(ep.env_state[:100, 7:9], axis=1).max() > 0.03
    assert np.linalg.norm(ep.env_state[250:, 7:9], axis=1).max() < 0.5  # held, no longer carried


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    out = tmp_path_factory.mktemp("mixed") / "d"
    spec = GenerateSpec(task="transfer_cube_moving", episodes=3, seed=7, workers=1,
                        strategies=("ref", "high", "near"), action_noise_std=0.01)
    return out, generate(spec, out, progress=False), spec


def test_strategy_label_recorded_and_seeded(mixed, capsys):
    out, m, _ = mixed
    labels = []
    for f, seed in zip(episode_files(out), m["kept"]):
        ep = read_episode(f, load_images=False)
        assert ep.attrs["strategy"] == pick_strategy(("ref", "high", "near"), seed) == m["strategy"][str(seed)]
        assert ep.env_state.shape[1] == 10
        labels.append(ep.attrs["strategy"])
    assert main(["data", "info", f"path={out}"]) == 0
    info = capsys.readouterr().out
    line = next(ln for ln in info.splitlines() if ln.startswith("strategies:"))
    for s in set(labels):
        assert f"{s} {labels.count(s)}" in line
    # the draw is uniform over the mixture and fixed by the seed
    draws = [pick_strategy(("ref", "high", "near"), s) for s in range(300)]
    assert draws == [pick_strategy(("ref", "high", "near"), s) for s in range(300)]
    assert all(60 < draws.count(s) < 140 for s in ("ref", "high", "near"))


def test_seeds_fix_everything(mixed, tmp_path):
    out, m, spec = mixed
    m2 = generate(GenerateSpec(**{**spec.__dict__, "episodes": 2, "workers": 2}), tmp_path / "again", progress=False)
    assert m2["kept"] == m["kept"][:2]
    for i in range(2):
        a = read_episode(out / f"episode_{i}.hdf5")
        b = read_episode(tmp_path / "again" / f"episode_{i}.hdf5")
        for k in ("action", "qpos", "qvel", "env_state"):
            np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
        assert a.attrs["strategy"] == b.attrs["strategy"]
    # a different mixture in the same directory is refused rather than mixed in
    with pytest.raises(ValueError, match="already holds a dataset"):
        generate(GenerateSpec(**{**spec.__dict__, "strategies": ("ref",)}), out, progress=False)


@pytest.mark.parametrize("args,msg", [
    (["task=transfer_cube", "strategies=ref,bogus"], "unknown strategy 'bogus'"),
    (["task=insertion", "strategies=quick"], "task insertion has no strategy 'quick'"),
    (["task=transfer_cube", "strategies=ref,ref"], "listed twice"),
    (["task=transfer_cube", "data.action_noise_std=-0.1"], "data.action_noise_std"),
    (["task=transfer_cube", "noise=-1"], "data.noise"),
])
def test_bad_variant_input_exits_2(args, msg, capsys, tmp_path):
    assert main(["data", "generate", f"out={tmp_path / 'x'}", *args]) == 2
    assert msg in capsys.readouterr().err
    assert not (tmp_path / "x").exists()  # nothing written


def test_negative_eval_noise_exits_2(capsys):
    assert main(["validate", "recipe=flow_transfer_cube_dyn", "eval.action_noise_std=-0.02"]) == 2
    assert "eval.action_noise_std" in capsys.readouterr().err


@pytest.mark.parametrize("recipe", ["flow_transfer_cube_dyn", "diffusion_transfer_cube_dyn", "act_transfer_cube_dyn",
                                    "flow_insertion_mm", "diffusion_insertion_mm", "flow_transfer_cube_dyn_pixels"])
def test_variant_recipes_resolve(recipe):
    from remac_ft.config.loader import load_config

    cfg = load_config([f"recipe={recipe}"], command="pretrain")
    assert cfg.policy.chunk_size == 8 and list(cfg.eval.delays) == [0, 1, 2, 3, 4] and cfg.eval.horizons == "all"
    assert cfg.data.strategies and cfg.data.action_noise_std > 0
    assert cfg.eval.action_noise_std == cfg.data.action_noise_std
