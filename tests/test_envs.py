"""The ALOHA tasks on real dm_control/MuJoCo physics."""

import numpy as np
import pytest

from remac_ft.envs.aloha import ACTION_DIM, AlohaEnv, state_dim, state_vector


@pytest.mark.parametrize("task,n_obj", [("transfer_cube", 7), ("insertion", 14)])
def test_seed_alone_fixes_object_placement(task, n_obj):
    a, b = AlohaEnv(task), AlohaEnv(task)
    oa, _ = a.reset(seed=11)
    ob, _ = b.reset(seed=11)
    assert oa["env_state"].shape == (n_obj,)
    np.testing.assert_array_equal(oa["env_state"], ob["env_state"])
    oc, _ = a.reset(seed=12)
    assert not np.allclose(oa["env_state"][:3], oc["env_state"][:3])


def test_step_api_and_state_vector():
    env = AlohaEnv("transfer_cube", episode_len=3)
    obs, info = env.reset(seed=0)
    assert info["is_success"] is False
    a = np.concatenate([obs["qpos"]])  # hold the start pose
    for t in range(3):
        obs, r, term, trunc, info = env.step(a)
    assert r == 0.0 and not term and trunc  # truncated at episode_len, no success
    assert state_vector(obs, "state").shape == (state_dim("transfer_cube", "state"),)
    assert obs["qpos"].shape == (ACTION_DIM,)
    # state_noqvel: the same vector without the joint velocities
    full, novel = state_vector(obs, "state"), state_vector(obs, "state_noqvel")
    assert novel.shape == (state_dim("transfer_cube", "state_noqvel"),) == (21,)
    np.testing.assert_array_equal(novel, np.concatenate([full[:14], full[28:]]))


def test_pixels_render_named_cameras_at_size():
    env = AlohaEnv("insertion", "pixels", cameras=("top", "angle"), image_size=(48, 64))
    obs, _ = env.reset(seed=3)
    assert set(obs["images"]) == {"top", "angle"}
    assert obs["images"]["top"].shape == (48, 64, 3) and obs["images"]["top"].dtype == np.uint8
    assert obs["images"]["top"].std() > 0  # an actual picture
    assert env.physics.model.vis.quality.offsamples == 0  # fast CPU settings
    assert state_vector(obs, "pixels").shape == (14,)


def test_bad_arguments_name_the_problem():
    with pytest.raises(ValueError, match="unknown task 'stack'"):
        AlohaEnv("stack")
    with pytest.raises(ValueError, match="unknown camera"):
        AlohaEnv("transfer_cube", "pixels", cameras=("nope",))


def test_displace_object_moves_it():
    env = AlohaEnv("transfer_cube")
    obs, _ = env.reset(seed=0)
    before = env.physics.data.qpos[16:18].copy()
    env.displace_object([0.03, -0.02])
    np.testing.assert_allclose(env.physics.data.qpos[16:18], before + [0.03, -0.02])
