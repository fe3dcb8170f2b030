"""An action that breaks the simulation fails its episode instead of the whole evaluation."""

from __future__ import annotations

import numpy as np
import pytest

from remac_ft.envs.aloha import AlohaEnv


def test_invalid_physics_ends_the_episode_as_a_failure():
    env = AlohaEnv("transfer_cube", "state", episode_len=5)
    obs, _ = env.reset(3)
    with pytest.warns(UserWarning, match="simulation became invalid at step 1"):
        env.step(obs["qpos"])
        bad, reward, success, _, info = env.step(np.full(14, np.nan))  # MuJoCo: mjWARN_BADCTRL
    assert reward == 0.0 and not success and "BADCTRL" in info["physics_error"]
    assert np.isfinite(bad["qpos"]).all()  # the last valid observation
    for _ in range(3):  # later steps do not raise either; the episode still ends on time
        *_, truncated, info = env.step(obs["qpos"])
    assert truncated and info["physics_error"]
    env.reset(3)
    assert env.physics_error is None
    assert env.step(obs["qpos"])[4]["physics_error"] is None
