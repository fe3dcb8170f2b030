"""Scripted demonstrations: roll out the end-effector demonstrator, record the joint
trajectory, replay it in the joint-space task and keep only the successful replays
(the recipe of the ACT repository).

Seeds are tried in order (``remac_ft.seeds.data_seed``) and the first ``episodes``
successful ones are kept, so the kept set depends on the seed alone, not on the number
of workers or on interruptions. A rerun resumes: finished episodes and the tried seeds
recorded in ``manifest.json`` are kept.

Delay-sensitive variants (``remac_ft.variants``): ``strategies`` draws one strategy of a
multimodal closed-loop demonstrator per episode from its seed (recorded as the episode's
``strategy`` attribute and in the manifest); ``action_noise_std`` adds Gaussian noise to
every executed action of the joint-space replay -- joint positions in radians, the two
gripper entries in their normalized [0, 1] units, the same space and units as
``eval.action_noise_std`` -- while the recorded action stays the demonstrator's clean
command, so the policy learns the correction back to the plan from the perturbed states.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from remac_ft.data.episodes import Episode, write_episode
from remac_ft.seeds import data_seed

MANIFEST = "manifest.json"
# a worker's staging file and its own .tmp (left when pool.terminate() stops a worker mid-write)
STAGING_GLOB = ".seed*.part*"


@dataclass
class GenerateSpec:
    task: str = "transfer_cube"
    episodes: int = 50
    seed: int = 0
    obs_mode: str = "state"
    cameras: tuple[str, ...] = ("top",)
    image_size: tuple[int, int] = (120, 160)
    episode_len: int = 400
    noise: float = 0.0
    strategies: tuple[str, ...] = ()
    action_noise_std: float = 0.0
    workers: int = 2
    max_tries_factor: int = 4

    @classmethod
    def from_config(cls, cfg) -> "GenerateSpec":
        """The recording a resolved recipe trains on. Both state observation modes read the
        same state recordings (``remac_ft.envs.layouts.data_obs``)."""
        from remac_ft.envs.layouts import data_obs

        return cls(
            task=cfg.task.name, episodes=int(cfg.data.episodes), seed=int(cfg.data.seed),
            obs_mode=data_obs(cfg.task.obs), cameras=tuple(cfg.task.cameras), image_size=tuple(cfg.task.image_size),
            episode_len=int(cfg.task.episode_len), noise=float(cfg.data.noise), workers=int(cfg.data.workers),
            strategies=tuple(cfg.data.strategies), action_noise_std=float(cfg.data.action_noise_std),
        )


_ENVS: dict = {}


def _envs(spec: GenerateSpec):
    from remac_ft.envs.aloha import AlohaEnv

    key = (spec.task, spec.obs_mode, tuple(spec.cameras), tuple(spec.image_size), spec.episode_len)
    if key not in _ENVS:
        _ENVS[key] = (
            AlohaEnv(spec.task, "state", end_effector=True, episode_len=spec.episode_len),
            AlohaEnv(spec.task, spec.obs_mode, spec.cameras, spec.image_size, spec.episode_len),
        )
    return _ENVS[key]


def record_episode(spec: GenerateSpec, env_seed: int) -> tuple[Episode, float, float]:
    """One demonstration: returns the replayed episode, the scripted (EE) max reward and
    the replay's max reward."""
    from gym_aloha.constants import normalize_puppet_gripper_position

    from remac_ft.data.scripted import SCRIPTED_POLICIES
    from remac_ft.variants.catalog import noise_rng, pick_strategy
    from remac_ft.variants.demonstrators import make_demonstrator

    ee_env, env = _envs(spec)
    obs, _ = ee_env.reset(env_seed)
    strategy = pick_strategy(spec.strategies, env_seed)
    if strategy is None and spec.task in SCRIPTED_POLICIES:  # the original single demonstrator
        policy = SCRIPTED_POLICIES[spec.task](spec.noise, np.random.default_rng(env_seed))
    else:
        strategy = strategy or "ref"
        policy = make_demonstrator(spec.task, strategy, spec.noise, np.random.default_rng(env_seed))
    joint_traj, ctrl = [obs["qpos"].copy()], [obs["gripper_ctrl"].copy()]
    ee_rewards = []
    for _ in range(spec.episode_len):
        obs, r, *_ = ee_env.step(policy(obs))
        joint_traj.append(obs["qpos"].copy())
        ctrl.append(obs["gripper_ctrl"].copy())
        ee_rewards.append(r)
    # the joint trajectory commands the gripper with the demonstrator's gripper control,
    # not the measured finger position (as ACT does)
    actions = np.stack(joint_traj[: spec.episode_len]).astype(np.float64)
    c = np.stack(ctrl[: spec.episode_len])
    actions[:, 6] = normalize_puppet_gripper_position(c[:, 0])
    actions[:, 13] = normalize_puppet_gripper_position(c[:, 2])

    obs, _ = env.reset(env_seed)
    rng = noise_rng(env_seed)
    rec: dict[str, list] = {"qpos": [], "qvel": [], "env_state": [], "reward": []}
    images: dict[str, list] = {cam: [] for cam in env.cameras}
    for t in range(spec.episode_len):
        rec["qpos"].append(obs["qpos"])
        rec["qvel"].append(obs["qvel"])
        rec["env_state"].append(obs["env_state"])
        for cam in env.cameras:
            images[cam].append(obs["images"][cam])
        executed = actions[t]
        if spec.action_noise_std > 0:
            executed = executed + rng.normal(0.0, spec.action_noise_std, size=executed.shape)
        obs, r, *_ = env.step(executed)
        rec["reward"].append(r)
    ep = Episode(
        action=actions.astype(np.float32),
        qpos=np.stack(rec["qpos"]),
        qvel=np.stack(rec["qvel"]),
        env_state=np.stack(rec["env_state"]),
        images={cam: np.stack(v) for cam, v in images.items()},
        reward=np.asarray(rec["reward"], dtype=np.float32),
        attrs={
            "task": spec.task,
            "seed": int(env_seed),
            "dt": float(env.dt),
            "obs_mode": spec.obs_mode,
            "cameras": ",".join(env.cameras),
            "scripted_max_reward": float(max(ee_rewards)),
            **({"strategy": strategy} if strategy is not None else {}),
            **({"action_noise_std": spec.action_noise_std} if spec.action_noise_std > 0 else {}),
        },
    )
    return ep, float(max(ee_rewards)), float(ep.reward.max())


def _worker(args):
    spec, env_seed, out_dir = args
    t0 = time.time()
    from dm_control.rl.control import PhysicsError

    try:
        ep, ee_max, replay_max = record_episode(spec, env_seed)
    except PhysicsError:  # an unstable rollout (e.g. the cube jammed into a finger) is a failure
        return env_seed, False, False, None, time.time() - t0, None
    strategy = ep.attrs.get("strategy")
    success = replay_max >= 4
    tmp = None
    if success:
        tmp = Path(out_dir) / f".seed{env_seed}.hdf5.part"
        write_episode(tmp, ep)  # atomic write of the staging file; renamed by the parent
    return env_seed, ee_max >= 4, success, str(tmp) if tmp else None, time.time() - t0, strategy


def _load_manifest(out: Path) -> dict:
    p = out / MANIFEST
    if p.exists():
        return json.loads(p.read_text())
    return {"tried": [], "kept": [], "scripted_success": []}


def _save_manifest(out: Path, m: dict) -> None:
    tmp = out / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(m, indent=1))
    os.replace(tmp, out / MANIFEST)


def generate(spec: GenerateSpec, out: str | Path, progress: bool = True) -> dict:
    """Generate (or resume) a dataset; returns the manifest with tried/kept counts."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    m = _load_manifest(out)
    same = {"task": spec.task, "seed": spec.seed, "obs_mode": spec.obs_mode,
            "strategies": list(spec.strategies), "action_noise_std": spec.action_noise_std}
    defaults = {"strategies": [], "action_noise_std": 0.0}  # manifests written before these keys
    if m.get("spec") and {k: m["spec"].get(k, defaults.get(k)) for k in same} != same:
        raise ValueError(
            f"{out} already holds a dataset made with {m['spec']}; choose another out= or delete it"
        )
    m["spec"] = {**asdict(spec), "cameras": list(spec.cameras), "image_size": list(spec.image_size),
                 "strategies": list(spec.strategies)}
    for stale in out.glob(STAGING_GLOB):
        stale.unlink()
    kept = []
    for i, s in enumerate(m["kept"]):  # the longest run of episode files still on disk
        if not (out / f"episode_{i}.hdf5").exists():
            break
        kept.append(s)
    m["kept"] = kept
    tried = set(m["tried"])
    t_start = time.time()
    k = 0
    todo = []
    max_tries = spec.episodes * spec.max_tries_factor + 10
    while len(todo) + len(tried) < max_tries:
        s = data_seed(spec.seed, k)
        if s not in tried:
            todo.append(s)
        k += 1
    bar = tqdm(total=spec.episodes, initial=min(len(kept), spec.episodes), desc=f"{spec.task} demos", disable=not progress)
    if len(kept) < spec.episodes:
        ctx = mp.get_context("spawn")
        with ctx.Pool(max(1, spec.workers)) as pool:
            for env_seed, ee_ok, ok, tmp, _, strategy in pool.imap(_worker, [(spec, s, str(out)) for s in todo]):
                if len(kept) >= spec.episodes:
                    if tmp:
                        Path(tmp).unlink(missing_ok=True)
                    continue
                m["tried"].append(env_seed)
                if ee_ok:
                    m["scripted_success"].append(env_seed)
                if ok:
                    os.replace(tmp, out / f"episode_{len(kept)}.hdf5")
                    kept.append(env_seed)
                    m["kept"] = kept
                    if strategy is not None:
                        m.setdefault("strategy", {})[str(env_seed)] = strategy
                    bar.update(1)
                _save_manifest(out, m)
                if len(kept) >= spec.episodes:
                    pool.terminate()
                    break
    bar.close()
    for stale in out.glob(STAGING_GLOB):
        stale.unlink()
    m["kept"] = kept
    m["wall_time_s"] = m.get("wall_time_s", 0.0) + (time.time() - t_start)
    _save_manifest(out, m)
    if len(kept) < spec.episodes:
        raise RuntimeError(
            f"only {len(kept)} of {len(m['tried'])} scripted episodes succeeded; wanted {spec.episodes}"
        )
    return m
