"""Which environment a task name means: ALOHA (MuJoCo) or a Kinetix level (JAX).

The evaluation harness and the dataset ask here for the lockstep vector environment and
the observation/action sizes, so neither needs to know which simulator is behind a task.
Kinetix is imported only for Kinetix tasks (it is an optional extra).
"""

from __future__ import annotations

from remac_ft.kinetix.levels import is_kinetix_task, task_level


def make_vector_env(name: str, n_envs: int, workers: int = 0, obs: str = "state", cameras=("top",),
                    image_size=(120, 160), episode_len: int | None = None):
    if is_kinetix_task(name):
        from remac_ft.kinetix.env import VectorKinetixEnv

        return VectorKinetixEnv(n_envs, task_level(name), episode_len=episode_len)
    from remac_ft.envs.vector import VectorAlohaEnv

    return VectorAlohaEnv(n_envs, workers, name, obs, cameras, image_size, episode_len)


def state_dim(name: str, obs: str) -> int:
    if is_kinetix_task(name):
        from remac_ft.kinetix.env import get_level

        return get_level(task_level(name)).obs_dim
    from remac_ft.envs.aloha import state_dim as aloha_state_dim

    return aloha_state_dim(name, obs)


def action_dim(name: str) -> int:
    if is_kinetix_task(name):
        from remac_ft.kinetix.env import get_level

        return get_level(task_level(name)).action_dim
    from remac_ft.envs.aloha import ACTION_DIM

    return ACTION_DIM
