"""PPO experts for one Kinetix level, with RPO's action-mean perturbation (as RTC).

Why our own trainer: RTC's expert script pickles its policies and runs every level and
seed in one accelerator program; here one (level, seed) trains per process on a CPU and
must survive the 3-hour process limit. The actor and critic are separate 2-layer tanh
MLPs (width 256); the policy is a Gaussian in a pre-squash space, squashed by tanh for
motors and a sigmoid for thrusters, with the log-probability taken in the pre-squash
space (the squash's Jacobian does not depend on the parameters, so PPO's ratio is the
same). RPO: in the loss the mean is shifted by z ~ U(-alpha, alpha) per dimension.

Reward: the package's (sparse +1 solved / -1 failed, plus its distance shaping, scale
0.1); a timeout is terminal. Noise (std 0.1) is on every executed action, as in RTC.

Rollouts step the level's shared jitted batch step (``remac_ft.kinetix.env``) from a
Python loop; the PPO update is one jitted function. Everything random is keyed, so a
run is a pure function of its config.

Outputs in ``out``::

    config.json                      the PPOConfig
    train_state.safetensors          everything needed to continue (written every
                                     ckpt_every updates, atomically): parameters, Adam
                                     state, environment states, keys, counters
    policies/update_NNNNNN.safetensors  actor/critic parameters, with metadata
                                     solve_rate (training rollouts since the last
                                     checkpoint), env_steps, update, level, seed
    metrics.jsonl                    one line per update
"""

from __future__ import annotations

from remac_ft.kinetix import jaxsetup

jaxsetup.configure()

import dataclasses  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import os  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402
from safetensors.numpy import load_file, save_file  # noqa: E402

from remac_ft.kinetix.env import KinetixLevel, get_level  # noqa: E402
from remac_ft.kinetix.files import CONFIG_FILE, METRICS_FILE, POLICY_DIR, STATE_FILE  # noqa: E402, F401

LOG_STD_MIN, LOG_STD_MAX, MEAN_MAX = -10.0, 2.0, 5.0


class ExpertError(ValueError):
    """An expert directory or setting that cannot be used; the message says why."""


@dataclass
class PPOConfig:
    level: str
    seed: int = 0
    total_steps: int = 5_000_000  # environment steps
    num_envs: int = 64
    num_steps: int = 64  # rollout length per update
    num_minibatches: int = 4
    num_epochs: int = 4
    gamma: float = 0.995
    gae_lambda: float = 0.9
    clip_eps: float = 0.2
    v_coef: float = 0.5
    rpo_alpha: float = 0.3
    width: int = 256
    lr: float = 3e-4
    grad_clip: float = 1.0
    noise_std: float = 0.1
    ckpt_every: int = 5  # updates between checkpoints

    def __post_init__(self):
        for k in ("total_steps", "num_envs", "num_steps", "num_minibatches", "num_epochs", "width", "ckpt_every"):
            if int(getattr(self, k)) < 1:
                raise ExpertError(f"{k} must be >= 1, got {getattr(self, k)}")
        if (self.num_envs * self.num_steps) % self.num_minibatches:
            raise ExpertError(f"num_envs * num_steps = {self.num_envs * self.num_steps} must be divisible by "
                              f"num_minibatches = {self.num_minibatches}")

    @property
    def steps_per_update(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def num_updates(self) -> int:
        return math.ceil(self.total_steps / self.steps_per_update)

    def run_identity(self) -> dict:
        """What must match to continue a run (total_steps may grow)."""
        d = dataclasses.asdict(self)
        d.pop("total_steps")
        return d


# ----------------------------------------------------------------------------- networks

def init_params(key, obs_dim: int, action_dim: int, width: int) -> dict:
    """Flat dict of arrays (saved as is): actor a0..a2, critic c0..c2, logstd."""
    ortho = jax.nn.initializers.orthogonal
    sizes = [(obs_dim, width), (width, width)]
    params, keys = {}, jax.random.split(key, 6)
    for net, out_dim, out_scale, off in (("a", action_dim, 0.01, 0), ("c", 1, 1.0, 3)):
        for i, (n_in, n_out) in enumerate(sizes + [(width, out_dim)]):
            scale = math.sqrt(2) if i < 2 else out_scale
            params[f"{net}{i}.w"] = ortho(scale)(keys[off + i], (n_in, n_out), jnp.float32)
            params[f"{net}{i}.b"] = jnp.zeros((n_out,), jnp.float32)
    params["logstd"] = jnp.zeros((action_dim,), jnp.float32)
    return params


def _mlp(params, net, x):
    for i in range(3):
        x = x @ params[f"{net}{i}.w"] + params[f"{net}{i}.b"]
        if i < 2:
            x = jnp.tanh(x)
    return x


def policy_dist(params, obs):
    mean = jnp.clip(_mlp(params, "a", obs), -MEAN_MAX, MEAN_MAX)
    std = jnp.exp(jnp.clip(params["logstd"], LOG_STD_MIN, LOG_STD_MAX))
    return mean, jnp.broadcast_to(std, mean.shape)


def value_fn(params, obs):
    return _mlp(params, "c", obs)[..., 0]


def log_prob(u, mean, std):
    return jnp.sum(-0.5 * ((u - mean) / std) ** 2 - jnp.log(std) - 0.5 * math.log(2 * math.pi), axis=-1)


def squash(u, num_motors: int):
    """Pre-squash sample -> action: tanh for motors ([-1, 1]), sigmoid for thrusters ([0, 1])."""
    return jnp.concatenate([jnp.tanh(u[..., :num_motors]), jax.nn.sigmoid(u[..., num_motors:])], axis=-1)


@jax.jit
def _act(params, obs, key):
    mean, std = policy_dist(params, obs)
    u = mean + std * jax.random.normal(key, mean.shape)
    return u, log_prob(u, mean, std), value_fn(params, obs)


_squash = jax.jit(squash, static_argnums=1)


def sample_action(params, obs, key, num_motors: int, deterministic: bool = False):
    """Actions of a batch of observations from one expert's parameters."""
    mean, std = policy_dist(params, obs)
    u = mean if deterministic else mean + std * jax.random.normal(key, mean.shape)
    return squash(u, num_motors)


# ----------------------------------------------------------------------------- update

def _make_learn(cfg: PPOConfig, tx):
    n_batch = cfg.steps_per_update
    mb = n_batch // cfg.num_minibatches

    def loss_fn(params, batch, key):
        obs, u, old_logp, old_v, adv, ret = batch
        mean, std = policy_dist(params, obs)
        z = jax.random.uniform(key, mean.shape, minval=-cfg.rpo_alpha, maxval=cfg.rpo_alpha)
        logp = log_prob(u, mean + z, std)
        ratio = jnp.exp(logp - old_logp)
        nadv = (adv - adv.mean()) / (adv.std() + 1e-8)
        pg = jnp.maximum(-nadv * ratio, -nadv * jnp.clip(ratio, 1 - cfg.clip_eps, 1 + cfg.clip_eps)).mean()
        v = value_fn(params, obs)
        v_clip = old_v + jnp.clip(v - old_v, -cfg.clip_eps, cfg.clip_eps)
        v_loss = 0.5 * jnp.maximum((v - ret) ** 2, (v_clip - ret) ** 2).mean()
        approx_kl = ((ratio - 1) - (logp - old_logp)).mean()
        return pg + cfg.v_coef * v_loss, {"pg_loss": pg, "v_loss": v_loss, "approx_kl": approx_kl}

    @jax.jit
    def learn(params, opt_state, traj, last_value, key):
        obs, u, logp, value, reward, done = traj

        def gae_step(carry, x):
            gae, next_v = carry
            r, v, d = x
            delta = r + cfg.gamma * next_v * (1 - d) - v
            gae = delta + cfg.gamma * cfg.gae_lambda * (1 - d) * gae
            return (gae, v), gae

        _, adv = jax.lax.scan(gae_step, (jnp.zeros_like(last_value), last_value),
                              (reward, value, done.astype(jnp.float32)), reverse=True)
        ret = adv + value
        flat = jax.tree.map(lambda x: x.reshape((n_batch,) + x.shape[2:]), (obs, u, logp, value, adv, ret))

        def epoch(carry, k):
            params, opt_state = carry
            k_perm, k_mb = jax.random.split(k)
            perm = jax.random.permutation(k_perm, n_batch)
            batches = jax.tree.map(lambda x: x[perm].reshape((cfg.num_minibatches, mb) + x.shape[1:]), flat)

            def minibatch(carry, xs):
                params, opt_state = carry
                batch, kk = xs
                (loss, info), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, batch, kk)
                updates, opt_state = tx.update(grads, opt_state, params)
                return (optax.apply_updates(params, updates), opt_state), {**info, "loss": loss}

            return jax.lax.scan(minibatch, (params, opt_state),
                                (batches, jax.random.split(k_mb, cfg.num_minibatches)))

        (params, opt_state), info = jax.lax.scan(epoch, (params, opt_state), jax.random.split(key, cfg.num_epochs))
        return params, opt_state, jax.tree.map(jnp.mean, info)

    return learn


# ----------------------------------------------------------------------------- state

def _initial_state(cfg: PPOConfig, level: KinetixLevel, tx) -> dict:
    key = jax.random.PRNGKey(cfg.seed)
    k_init, k_policy, k_env = jax.random.split(key, 3)
    params = init_params(k_init, level.obs_dim, level.action_dim, cfg.width)
    states, obs = level.initial(cfg.num_envs)
    return {
        "params": params, "opt_state": tx.init(params), "env_states": states, "obs": obs,
        "env_keys": jax.random.split(k_env, cfg.num_envs), "policy_key": k_policy,
        "ep_return": jnp.zeros(cfg.num_envs, jnp.float32), "ep_len": jnp.zeros(cfg.num_envs, jnp.int32),
        "update": jnp.asarray(0, jnp.int32),
    }


def save_state(path: Path, state: dict, cfg: PPOConfig, extra: dict | None = None) -> None:
    leaves, treedef = jax.tree_util.tree_flatten(state)
    arrays = {f"{i:05d}": np.asarray(x) for i, x in enumerate(leaves)}
    meta = {"config": json.dumps(dataclasses.asdict(cfg)), "treedef": str(treedef),
            "update": str(int(state["update"])), **{k: str(v) for k, v in (extra or {}).items()}}
    tmp = path.with_name(path.name + ".tmp")
    save_file(arrays, str(tmp), metadata=meta)
    os.replace(tmp, path)


def load_state(path: Path, template: dict) -> dict:
    """The train state saved at ``path``, in the structure of ``template`` (shapes checked)."""
    arrays = load_file(str(path))
    leaves, treedef = jax.tree_util.tree_flatten(template)
    if len(arrays) != len(leaves):
        raise ExpertError(f"{path}: holds {len(arrays)} arrays, this trainer needs {len(leaves)}; "
                          f"it was written by another version or configuration (start a new out= directory)")
    out = []
    for i, t in enumerate(leaves):
        a = arrays[f"{i:05d}"]
        if a.shape != np.shape(t) or a.dtype != np.asarray(t).dtype:
            raise ExpertError(f"{path}: array {i} is {a.dtype}{a.shape}, expected {np.asarray(t).dtype}"
                              f"{np.shape(t)}; it does not belong to this configuration")
        out.append(jnp.asarray(a))
    return jax.tree_util.tree_unflatten(treedef, out)


def save_policy(path: Path, params: dict, meta: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    save_file({k: np.asarray(v) for k, v in params.items()}, str(tmp),
              metadata={k: json.dumps(v) for k, v in meta.items()})
    os.replace(tmp, path)


def load_policy(path: Path) -> tuple[dict, dict]:
    from safetensors import safe_open

    with safe_open(str(path), framework="numpy") as f:
        meta = {k: json.loads(v) for k, v in (f.metadata() or {}).items()}
        params = {k: f.get_tensor(k) for k in f.keys()}
    return params, meta


# ----------------------------------------------------------------------------- training

class PPOTrainer:
    """One expert: ``train()`` runs (or continues) to ``cfg.total_steps`` environment steps."""

    def __init__(self, cfg: PPOConfig, out: str | Path, resume: bool = False):
        self.cfg = cfg
        self.out = Path(out)
        self.level = get_level(cfg.level)
        self.tx = optax.chain(optax.clip_by_global_norm(cfg.grad_clip), optax.adam(cfg.lr))
        self.learn = _make_learn(cfg, self.tx)
        self.state = _initial_state(cfg, self.level, self.tx)
        state_path = self.out / STATE_FILE
        if state_path.exists():
            if not resume:
                raise ExpertError(f"{self.out} already holds an expert run; pass resume=true to continue it "
                                  f"or choose another out= directory")
            saved = json.loads((self.out / CONFIG_FILE).read_text())
            want = cfg.run_identity()
            have = {k: v for k, v in saved.items() if k != "total_steps"}
            if have != want:
                diff = sorted(k for k in want if have.get(k) != want[k])
                raise ExpertError(f"{self.out} was trained with other settings ({', '.join(diff)}); "
                                  f"resume with the same ones or choose another out= directory")
            self.state = load_state(state_path, self.state)
            print(f"[remac-ft] resuming expert {cfg.level} seed {cfg.seed} at update {int(self.state['update'])}")
        self._pending = {"episodes": 0, "solved": 0}

    @property
    def update(self) -> int:
        return int(self.state["update"])

    def _rollout(self):
        cfg, lv, s = self.cfg, self.level, self.state
        params, keys, states, obs = s["params"], s["env_keys"], s["env_states"], s["obs"]
        ep_ret, ep_len, key = s["ep_return"], s["ep_len"], s["policy_key"]
        frozen = jnp.zeros(cfg.num_envs, bool)
        traj = {k: [] for k in ("obs", "u", "logp", "value", "reward", "done")}
        finished, solved_n, returns = 0, 0, []
        for _ in range(cfg.num_steps):
            key, k = jax.random.split(key)
            u, logp, value = _act(params, obs, k)
            action = _squash(u, lv.num_motors)
            traj["obs"].append(obs)
            keys, states, obs, reward, done, solved = lv.step(keys, states, obs, action, frozen, cfg.noise_std, True)
            for name, v in (("u", u), ("logp", logp), ("value", value), ("reward", reward), ("done", done)):
                traj[name].append(v)
            ep_ret = ep_ret + reward
            ep_len = ep_len + 1
            d = np.asarray(done)
            if d.any():
                finished += int(d.sum())
                solved_n += int(np.asarray(solved).sum())
                returns += np.asarray(ep_ret)[d].tolist()
                ep_ret = jnp.where(done, 0.0, ep_ret)
                ep_len = jnp.where(done, 0, ep_len)
        s.update(env_keys=keys, env_states=states, obs=obs, ep_return=ep_ret, ep_len=ep_len, policy_key=key)
        stacked = tuple(jnp.stack(traj[k]) for k in ("obs", "u", "logp", "value", "reward", "done"))
        return stacked, {"episodes": finished, "solved": solved_n,
                         "return": float(np.mean(returns)) if returns else None}

    def step(self) -> dict:
        """One PPO update (a rollout of num_envs x num_steps, then the epochs)."""
        t0 = time.time()
        traj, ep = self._rollout()
        t1 = time.time()
        s = self.state
        key, k_learn = jax.random.split(s["policy_key"])
        last_v = value_fn(s["params"], s["obs"])
        params, opt_state, info = self.learn(s["params"], s["opt_state"], traj, last_v, k_learn)
        s.update(params=params, opt_state=opt_state, policy_key=key, update=s["update"] + 1)
        info = {k: float(v) for k, v in info.items()}
        t2 = time.time()
        self._pending["episodes"] += ep["episodes"]
        self._pending["solved"] += ep["solved"]
        return {"update": self.update, "env_steps": self.update * self.cfg.steps_per_update,
                "episodes": ep["episodes"], "solve_rate": ep["solved"] / ep["episodes"] if ep["episodes"] else None,
                "return": ep["return"], "rollout_s": round(t1 - t0, 3), "learn_s": round(t2 - t1, 3), **info}

    def checkpoint(self) -> dict:
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / POLICY_DIR).mkdir(exist_ok=True)
        n, k = self._pending["episodes"], self._pending["solved"]
        meta = {"level": self.cfg.level, "seed": self.cfg.seed, "update": self.update,
                "env_steps": self.update * self.cfg.steps_per_update,
                "solve_rate": k / n if n else 0.0, "episodes": n}
        save_policy(self.out / POLICY_DIR / f"update_{self.update:06d}.safetensors", self.state["params"], meta)
        save_state(self.out / STATE_FILE, self.state, self.cfg)
        self._pending = {"episodes": 0, "solved": 0}
        return meta

    def train(self, log=print) -> dict:
        cfg = self.cfg
        self.out.mkdir(parents=True, exist_ok=True)
        tmp = self.out / (CONFIG_FILE + ".tmp")
        tmp.write_text(json.dumps(dataclasses.asdict(cfg), indent=1))
        os.replace(tmp, self.out / CONFIG_FILE)
        mpath = self.out / METRICS_FILE
        if mpath.exists():  # drop lines past the resumed update (written after the last checkpoint)
            lines = [ln for ln in mpath.read_text().splitlines() if ln and json.loads(ln)["update"] <= self.update]
            mpath.write_text("".join(ln + "\n" for ln in lines))
        t_start, start_update = time.time(), self.update
        last = None
        while self.update < cfg.num_updates:
            m = self.step()
            m["wall_s"] = round(time.time() - t_start, 2)
            with mpath.open("a") as f:
                f.write(json.dumps(m) + "\n")
            if self.update % cfg.ckpt_every == 0 or self.update == cfg.num_updates:
                last = self.checkpoint()
                sps = (self.update - start_update) * cfg.steps_per_update / max(time.time() - t_start, 1e-9)
                log(f"[remac-ft] {cfg.level} seed {cfg.seed}: update {self.update}/{cfg.num_updates}, "
                    f"{last['env_steps']:,} steps, solve rate {last['solve_rate']:.3f} "
                    f"({last['episodes']} episodes), {sps:.0f} steps/s")
        return {"updates": self.update, "env_steps": self.update * cfg.steps_per_update,
                "wall_s": round(time.time() - t_start, 1), "last_checkpoint": last}


def expert_checkpoints(expert_dir: str | Path) -> list[tuple[Path, dict]]:
    """(file, metadata) of every policy checkpoint of one expert run, oldest first."""
    d = Path(expert_dir) / POLICY_DIR
    if not d.is_dir():
        raise ExpertError(f"{expert_dir} holds no expert checkpoints (train one with "
                          f"`remac-ft kinetix train-expert level=NAME seed=S out={expert_dir}`)")
    out = []
    for p in sorted(d.glob("update_*.safetensors")):
        out.append((p, load_policy(p)[1]))
    if not out:
        raise ExpertError(f"{d} holds no update_*.safetensors checkpoints")
    return out


_sample = jax.jit(sample_action, static_argnums=(3, 4))


def evaluate_expert(level: str, params: dict, seeds: list[int], num_envs: int = 64,
                    noise_std: float = 0.1, deterministic: bool = False) -> dict:
    """Solve rate of one expert over episodes ``seeds`` (fixed level start, noise on executed
    actions, stochastic policy unless ``deterministic``): {"episodes", "solved", "lengths"}."""
    from remac_ft.kinetix.env import ENV_STREAM, POLICY_STREAM, episode_key

    lv = get_level(level)
    params = {k: jnp.asarray(v) for k, v in params.items()}
    solved, lengths = [], []
    for i in range(0, len(seeds), num_envs):
        batch = list(seeds[i:i + num_envs])
        m = len(batch)
        states, obs = lv.initial(num_envs)
        env_keys = np.stack([episode_key(s, ENV_STREAM) for s in batch] + [np.zeros(2, np.uint32)] * (num_envs - m))
        key = jax.random.PRNGKey(int(episode_key(batch[0], POLICY_STREAM)[1]))
        done = np.arange(num_envs) >= m
        got = np.zeros(num_envs, bool)
        length = np.zeros(num_envs, int)
        for _ in range(lv.max_steps):
            key, k = jax.random.split(key)
            a = _sample(params, obs, k, lv.num_motors, deterministic)
            env_keys, states, obs, _, d, s = lv.step(env_keys, states, obs, a, done, noise_std, False)
            d, s = np.asarray(d), np.asarray(s)
            length += ~done
            got |= s
            done |= d
            if done.all():
                break
        solved += got[:m].tolist()
        lengths += length[:m].tolist()
    return {"episodes": len(solved), "solved": int(sum(solved)), "lengths": lengths}
