"""A Kinetix level behind the lockstep-batch interface the executor uses for ALOHA.

``KinetixLevel`` holds one level: fixed start state (the level as designed, no
randomisation), symbolic-flat observations, continuous actions (motors in [-1, 1],
thrusters in [0, 1]; the package clips), episodes end at success, failure or 256 steps.
Its one jitted, vmapped ``step`` serves evaluation, PPO rollouts and demonstrations, so a
level compiles once per batch size (and the persistent cache of ``jaxsetup`` keeps it).
Inside that step, optional Gaussian noise (RTC: std 0.1) is added to the executed action.

Randomness is per episode: each slot carries its own key, made from the episode's seed,
so an episode's noise does not depend on the batch or slot it ran in. A finished episode
is frozen (same state, reward 0) until the slot is reset, or restarted from the level's
start when ``auto_reset`` is on (PPO).

``VectorKinetixEnv`` wraps it in ``remac_ft.envs.vector.VectorAlohaEnv``'s API
(``reset(seeds)``, ``step(actions, mask)``, ``close``) so ``run_episodes`` and the
evaluation harness drive it unchanged.
"""

from __future__ import annotations

from remac_ft.kinetix import jaxsetup

jaxsetup.configure()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from remac_ft.kinetix.levels import level_file  # noqa: E402

#: RTC's action noise on executed actions
ACTION_NOISE_STD = 0.1
# independent key streams of one episode
ENV_STREAM, POLICY_STREAM = 0, 1

_LEVELS: dict[str, "KinetixLevel"] = {}


def _strong(x):
    x = jnp.asarray(x)
    return jnp.asarray(x, dtype=x.dtype)


def episode_key(seed: int, stream: int = ENV_STREAM) -> np.ndarray:
    """A raw threefry key (uint32 pair) for episode ``seed`` and a stream."""
    seed = int(seed)
    if not 0 <= seed < 2**32:
        raise ValueError(f"episode seeds must be in [0, 2^32), got {seed}")
    return np.asarray(jax.random.fold_in(jax.random.PRNGKey(seed), stream), dtype=np.uint32)


class KinetixLevel:
    """One level's pure step/reset functions (use ``get_level``: one instance per level)."""

    def __init__(self, name: str):
        from kinetix.environment import ActionType, ObservationType, make_kinetix_env
        from kinetix.util.saving import load_from_json_file

        self.name = name
        self.path = level_file(name)
        state, static, params = load_from_json_file(str(self.path))
        self.static, self.params = static, params
        self.env = make_kinetix_env(ActionType.CONTINUOUS, ObservationType.SYMBOLIC_FLAT, None, params, static,
                                    auto_reset=False)
        obs, start = self.env.reset(jax.random.PRNGKey(0), params, override_reset_state=state)
        # strong dtypes, as the step returns them (a weakly typed start would compile the step twice)
        self.start, self.start_obs = jax.tree.map(_strong, start), _strong(obs)
        self.obs_dim = int(obs.shape[-1])
        self.action_dim = int(self.env.action_space(params).shape[0])
        self.num_motors = int(static.num_motor_bindings)
        self.max_steps = int(params.max_timesteps)
        self._step = jax.jit(jax.vmap(self._step_one, in_axes=(0, 0, 0, 0, 0, None, None)))
        self._reset = jax.jit(self._reset_where)

    # -- single environment ---------------------------------------------------------------
    def _step_one(self, key, state, obs, action, frozen, noise_std, auto_reset):
        key, k_noise, k_env = jax.random.split(key, 3)
        executed = action + noise_std * jax.random.normal(k_noise, action.shape)
        n_obs, n_state, reward, done, info = self.env.step(k_env, state, executed, self.params)
        solved = done & info["GoalR"]
        restart = done & auto_reset
        n_state = jax.tree.map(lambda s0, s: jnp.where(restart, s0, s), self.start, n_state)
        n_obs = jnp.where(restart, self.start_obs, n_obs)
        keep = lambda old, new: jnp.where(frozen, old, new)  # noqa: E731
        return (keep(key, key), jax.tree.map(keep, state, n_state), keep(obs, n_obs),
                jnp.where(frozen, 0.0, reward), done & ~frozen, solved & ~frozen)

    def _reset_where(self, states, obs, mask):
        st = jax.tree.map(lambda s0, s: jnp.where(mask.reshape((-1,) + (1,) * (s.ndim - 1)), s0[None], s),
                          self.start, states)
        return st, jnp.where(mask[:, None], self.start_obs[None], obs)

    # -- batches ---------------------------------------------------------------------------
    def initial(self, n: int):
        """(states, obs) of n environments at the level's start."""
        states = jax.tree.map(lambda s: jnp.broadcast_to(s, (n,) + jnp.shape(s)), self.start)
        return states, jnp.broadcast_to(self.start_obs, (n, self.obs_dim))

    def step(self, keys, states, obs, actions, frozen, noise_std: float = 0.0, auto_reset: bool = False):
        """One step of a batch: returns (keys, states, obs, rewards, dones, solved). ``frozen``
        (n,) bool keeps those environments as they are (reward 0, not done)."""
        return self._step(jnp.asarray(keys, jnp.uint32), states, obs, jnp.asarray(actions, jnp.float32),
                          jnp.asarray(frozen, bool), jnp.float32(noise_std), jnp.asarray(bool(auto_reset)))

    def reset_where(self, states, obs, mask):
        """Put the environments where ``mask`` is true back at the level's start."""
        return self._reset(states, obs, jnp.asarray(mask, bool))


def get_level(name: str) -> KinetixLevel:
    if name not in _LEVELS:
        _LEVELS[name] = KinetixLevel(name)
    return _LEVELS[name]


class VectorKinetixEnv:
    """``n_envs`` episodes of one level in lockstep, with ``VectorAlohaEnv``'s API.

    ``noise_std`` adds noise inside the physics step (leave it 0 under the evaluation
    harness, whose executor adds ``eval.action_noise_std`` itself). The whole batch is
    always stepped (one compiled shape); slots beyond the active ones stay frozen.
    """

    def __init__(self, n_envs: int, level: str, noise_std: float = 0.0, workers: int = 0,
                 episode_len: int | None = None):
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        self.n_envs = int(n_envs)
        self.level = get_level(level)
        self.noise_std = float(noise_std)
        self.obs_mode = "symbolic"
        self.n_active = 0
        self._states, self._obs = self.level.initial(self.n_envs)
        self._keys = np.zeros((self.n_envs, 2), np.uint32)
        self._done = np.ones(self.n_envs, bool)

    def reset(self, seeds) -> dict:
        m = len(seeds)
        if not 1 <= m <= self.n_envs:
            raise ValueError(f"reset needs 1..{self.n_envs} seeds, got {m}")
        self._states, self._obs = self.level.initial(self.n_envs)
        self._keys = np.stack([episode_key(s) for s in seeds] +
                              [np.zeros(2, np.uint32)] * (self.n_envs - m)).astype(np.uint32)
        self._done = np.arange(self.n_envs) >= m
        self.n_active = m
        return {"state": np.asarray(self._obs[:m], dtype=np.float32)}

    def step(self, actions, mask=None):
        """Step the active episodes with ``actions`` (n_active, action_dim); ``mask`` steps only
        those. Returns (obs, rewards (n,), successes (n,)); a finished episode stays put."""
        m = self.n_active
        if m == 0:
            raise RuntimeError("step before reset")
        actions = np.asarray(actions, dtype=np.float32)
        if actions.ndim != 2 or actions.shape != (m, self.level.action_dim):
            raise ValueError(f"actions must be ({m}, {self.level.action_dim}), got {actions.shape}")
        full = np.zeros((self.n_envs, self.level.action_dim), np.float32)
        full[:m] = actions
        frozen = self._done.copy()
        if mask is not None:
            frozen[:m] |= ~np.asarray(mask, dtype=bool)
        keys, self._states, self._obs, rew, done, solved = self.level.step(
            self._keys, self._states, self._obs, full, frozen, self.noise_std, False)
        self._keys = np.asarray(keys)
        self._done |= np.asarray(done)
        return ({"state": np.asarray(self._obs[:m], dtype=np.float32)}, np.asarray(rew[:m], dtype=np.float64),
                np.asarray(solved[:m], dtype=bool))

    @property
    def done(self) -> np.ndarray:
        return self._done[: self.n_active].copy()

    def displace(self, i: int, offset) -> None:
        raise ValueError("object displacement is an ALOHA perturbation; set eval.displace_prob=0 for Kinetix")

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
