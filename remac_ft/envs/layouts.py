"""What a policy's flat state holds in each observation mode (no MuJoCo import, so the config
loader and the dataset can use it).

state: qpos (14) + qvel (14) + object pose(s) (7 or 14); state_noqvel: the same without the
joint velocities (what an image policy's proprioception holds, as in ACT, plus the object
pose); pixels: qpos (14), as in ACT, with the images alongside; qpos: the joint positions
alone (LeRobot's ALOHA-sim datasets carry ``observation.state`` and ``action`` only); symbolic: a Kinetix
level's symbolic-flat observation (Kinetix tasks only). Every recorded episode stores
qpos, qvel and the object pose, so both state modes read the same recordings.
"""

from __future__ import annotations

STATE_LAYOUTS: dict[str, tuple[str, ...]] = {
    "state": ("qpos", "qvel", "env_state"),
    "state_noqvel": ("qpos", "env_state"),
    "pixels": ("qpos",),
    "qpos": ("qpos",),
    # Kinetix: the symbolic-flat observation, stored as env_state (remac_ft.kinetix.demos)
    "symbolic": ("env_state",),
}


def data_obs(obs: str) -> str:
    """The recording an observation mode reads: ``data/<task>_state`` or ``_pixels``."""
    return obs if obs in ("pixels", "symbolic") else "state"
