"""VectorAlohaEnv: in-process and worker processes agree with single AlohaEnvs."""

import numpy as np
import pytest

from remac_ft.envs.aloha import AlohaEnv, state_dim, state_vector
from remac_ft.envs.vector import VectorAlohaEnv

SEEDS = [101, 202, 303]


def _reference(seeds, actions, task="transfer_cube"):
    out = []
    for s in seeds:
        env = AlohaEnv(task)
        obs, _ = env.reset(s)
        for a in actions:
            obs, *_ = env.step(a)
        out.append(state_vector(obs, "state"))
    return np.stack(out)


def _actions(n_steps=5):
    env = AlohaEnv("transfer_cube")
    obs, _ = env.reset(0)
    return [obs["qpos"] + 0.01 * k for k in range(n_steps)]


@pytest.mark.parametrize("workers", [0, 2])
def test_matches_single_envs(workers):
    acts = _actions()
    with VectorAlohaEnv(3, workers=workers, task="transfer_cube") as venv:
        obs = venv.reset(SEEDS)
        assert obs["state"].shape == (3, state_dim("transfer_cube", "state")) and "images" not in obs
        # object placement differs by seed
        assert not np.allclose(obs["state"][0, 28:], obs["state"][1, 28:])
        for a in acts:
            obs, rewards, successes = venv.step(np.stack([a] * 3))
        assert rewards.shape == (3,) and successes.dtype == bool
        np.testing.assert_allclose(obs["state"], _reference(SEEDS, acts), atol=1e-6)
        # a partial batch (fewer seeds than envs) and a mask that freezes one episode
        obs = venv.reset(SEEDS[:2])
        before = obs["state"].copy()
        obs, rewards, _ = venv.step(np.stack([acts[0]] * 2), mask=np.array([True, False]))
        np.testing.assert_array_equal(obs["state"][1], before[1])
        assert not np.allclose(obs["state"][0], before[0]) and rewards[1] == 0
        # displacement moves the object, seen from the next step
        venv.displace(0, (0.03, -0.02))
        moved, *_ = venv.step(np.stack([acts[0]] * 2))
        np.testing.assert_allclose(moved["state"][0, 28:30] - obs["state"][0, 28:30], [0.03, -0.02], atol=2e-3)
        with pytest.raises(ValueError, match="actions must be"):
            venv.step(np.zeros((3, 14)))


def test_pixels_in_process():
    with VectorAlohaEnv(2, workers=0, obs_mode="pixels", cameras=("top", "angle"), image_size=(24, 32)) as venv:
        obs = venv.reset([1, 2])
        assert obs["images"].shape == (2, 2, 24, 32, 3) and obs["images"].dtype == np.uint8
        assert obs["state"].shape == (2, 14) and obs["images"].std() > 0


def test_worker_error_is_reported():
    with pytest.raises(RuntimeError, match="env worker 0 failed"):
        VectorAlohaEnv(1, workers=1, task="transfer_cube", cameras=("nope",), obs_mode="pixels")
