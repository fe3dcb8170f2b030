"""Demonstrations for one Kinetix level from a mixture of PPO experts (as RTC).

Each episode picks an expert seed uniformly among those with a qualifying checkpoint
(training solve rate >= ``min_solve_rate``; RTC uses 0.65), then one of that seed's
qualifying checkpoints uniformly, and samples actions from that stochastic policy; the
environment adds Gaussian noise (std 0.1) to every executed action. Episodes run until
the level ends them (solved, failed or 256 steps); all are kept, solved or not.

Format: remac-ft's episode format (``remac_ft.data.episodes``, one HDF5 file each), so
the chunk dataset and the training commands read it unchanged::

    /action                    (T, 6)    the expert's commanded action (before the noise)
    /observations/env_state    (T, obs)  the symbolic-flat observation
    /observations/qpos, qvel   (T, 0)    empty (no robot joints in Kinetix)
    /reward                    (T,)
    attrs: task, level, seed (the episode seed, remac_ft.seeds.data_seed), obs_mode
           "symbolic", expert_seed, expert_checkpoint, expert_update, expert_solve_rate,
           solved, noise_std

plus ``manifest.json`` (the checkpoints used, counts, wall time). An interrupted run
resumes: existing episode files are kept and only the missing indices are recorded.
"""

from __future__ import annotations

from remac_ft.kinetix import jaxsetup

jaxsetup.configure()

import json  # noqa: E402
import os  # noqa: E402
import time  # noqa: E402
from functools import partial  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from remac_ft.data.episodes import Episode, write_episode  # noqa: E402
from remac_ft.kinetix.env import ACTION_NOISE_STD, ENV_STREAM, POLICY_STREAM, episode_key, get_level  # noqa: E402
from remac_ft.kinetix.ppo import ExpertError, expert_checkpoints, load_policy, sample_action  # noqa: E402
from remac_ft.seeds import data_seed  # noqa: E402

_CHOICE_STREAM = 7


def qualifying_checkpoints(expert_dirs: dict[int, Path], min_solve_rate: float) -> dict[int, list[tuple[Path, dict]]]:
    """expert seed -> its checkpoints with solve_rate >= min_solve_rate (seeds with none dropped)."""
    out = {}
    for seed, d in expert_dirs.items():
        good = [(p, m) for p, m in expert_checkpoints(d) if m.get("solve_rate", 0.0) >= min_solve_rate]
        if good:
            out[seed] = good
    if not out:
        best = {s: max(m.get("solve_rate", 0.0) for _, m in expert_checkpoints(d)) for s, d in expert_dirs.items()}
        raise ExpertError(
            f"no expert checkpoint reaches solve rate {min_solve_rate} (best per seed: "
            + ", ".join(f"seed {s}: {v:.3f}" for s, v in best.items())
            + "); train longer (`remac-ft kinetix train-expert ... steps=N resume=true`) or lower the threshold"
        )
    return out


@partial(jax.jit, static_argnums=(4,))
def _mixture_act(stacked, idx, obs, keys, num_motors):
    def one(i, o, k):
        params = jax.tree.map(lambda x: x[i], stacked)
        k, sub = jax.random.split(k)
        return sample_action(params, o[None], sub, num_motors)[0], k

    return jax.vmap(one)(idx, obs, keys)


def record_demos(level: str, expert_dirs: dict[int, str | Path], out: str | Path, episodes: int, *,
                 seed: int = 0, noise_std: float = ACTION_NOISE_STD, min_solve_rate: float = 0.65,
                 num_envs: int = 32, task: str | None = None, progress=None) -> dict:
    """Record ``episodes`` episodes into ``out``; returns the manifest."""
    out = Path(out)
    lv = get_level(level)
    quals = qualifying_checkpoints({int(s): Path(d) for s, d in expert_dirs.items()}, min_solve_rate)
    flat = [(s, p, m) for s in sorted(quals) for p, m in quals[s]]
    stacked = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(a) for a in x]), *[load_policy(p)[0] for _, p, _ in flat])
    seeds_with = sorted(quals)
    out.mkdir(parents=True, exist_ok=True)
    todo = [k for k in range(int(episodes)) if not (out / f"episode_{k}.hdf5").exists()]
    t0 = time.time()

    def choose(env_seed: int) -> int:
        rng = np.random.default_rng([env_seed, _CHOICE_STREAM])
        s = seeds_with[int(rng.integers(len(seeds_with)))]
        j = int(rng.integers(len(quals[s])))
        return next(i for i, (fs, fp, _) in enumerate(flat) if fs == s and fp == quals[s][j][0])

    n = max(1, min(int(num_envs), len(todo))) if todo else 0
    solved_total = 0
    if n:
        states, obs = lv.initial(n)
        env_keys = np.zeros((n, 2), np.uint32)
        pol_keys = np.zeros((n, 2), np.uint32)
        slot_ep = [-1] * n
        slot_idx = np.zeros(n, np.int32)
        buf = [None] * n
        queue = list(todo)

        def start(i):
            k = queue.pop(0)
            s = data_seed(int(seed), k)
            slot_ep[i] = k
            slot_idx[i] = choose(s)
            env_keys[i] = episode_key(s, ENV_STREAM)
            pol_keys[i] = episode_key(s, POLICY_STREAM)
            buf[i] = {"obs": [], "action": [], "reward": []}

        for i in range(n):
            start(i)
        while any(e >= 0 for e in slot_ep):
            active = np.array([e >= 0 for e in slot_ep])
            actions, new_pol = _mixture_act(stacked, jnp.asarray(slot_idx), obs, jnp.asarray(pol_keys), lv.num_motors)
            pol_keys = np.array(new_pol)
            obs_np, act_np = np.asarray(obs), np.asarray(actions)
            keys, states, obs, rew, done, solved = lv.step(env_keys, states, obs, actions, ~active, noise_std, False)
            env_keys = np.array(keys)
            rew, done, solved = np.asarray(rew), np.asarray(done), np.asarray(solved)
            restart = np.zeros(n, bool)
            for i in np.flatnonzero(active):
                b = buf[i]
                b["obs"].append(obs_np[i])
                b["action"].append(act_np[i])
                b["reward"].append(float(rew[i]))
                if done[i]:
                    s_exp, p_exp, m_exp = flat[int(slot_idx[i])]
                    k = slot_ep[i]
                    T = len(b["action"])
                    ep = Episode(action=np.stack(b["action"]).astype(np.float32),
                                 qpos=np.zeros((T, 0), np.float32), qvel=np.zeros((T, 0), np.float32),
                                 env_state=np.stack(b["obs"]).astype(np.float32),
                                 reward=np.asarray(b["reward"], np.float32),
                                 attrs={"task": task or f"kinetix_{level}", "level": level,
                                        "seed": data_seed(int(seed), k), "obs_mode": "symbolic",
                                        "expert_seed": int(s_exp), "expert_checkpoint": p_exp.name,
                                        "expert_update": int(m_exp["update"]),
                                        "expert_solve_rate": float(m_exp["solve_rate"]),
                                        "solved": bool(solved[i]), "noise_std": float(noise_std)})
                    write_episode(out / f"episode_{k}.hdf5", ep)
                    solved_total += int(solved[i])
                    if progress:
                        progress(k)
                    if queue:
                        start(i)
                        restart[i] = True
                    else:
                        slot_ep[i] = -1
            if restart.any():
                states, obs = lv.reset_where(states, obs, restart)
    manifest = {
        "level": level, "episodes": int(episodes), "recorded_now": len(todo), "solved_now": solved_total,
        "seed": int(seed), "noise_std": float(noise_std), "min_solve_rate": float(min_solve_rate),
        "checkpoints": [{"expert_seed": s, "file": str(p), "update": m["update"], "solve_rate": m["solve_rate"]}
                        for s, p, m in flat],
        "wall_time_s": round(time.time() - t0, 1),
    }
    tmp = out / "manifest.json.tmp"
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, out / "manifest.json")
    return manifest
