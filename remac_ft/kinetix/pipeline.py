"""The recipe pipeline's dataset step for Kinetix tasks: experts (trained when missing or
short), then demonstrations from their mixture.

``remac-ft fit recipe=flow_kinetix_<level>`` calls ``ensure_demos`` through
``remac_ft.training.common.ensure_dataset``; the ``kinetix.*`` recipe keys say where the
experts live, how long each trains (env steps), and which checkpoints qualify. An
expert that already reached ``kinetix.expert_steps`` is not touched; a shorter one is
continued from its last checkpoint (the PPO settings must then match).
"""

from __future__ import annotations

from pathlib import Path

from remac_ft.data.episodes import DatasetError, episode_files
from remac_ft.kinetix.levels import task_level


def experts_root(cfg) -> Path:
    if cfg.kinetix.experts_dir:
        return Path(cfg.kinetix.experts_dir)
    return Path("runs/kinetix_experts" + ("_smoke" if cfg.smoke else "")) / task_level(cfg.task.name)


def ensure_experts(cfg) -> dict[int, Path]:
    from remac_ft.kinetix.ppo import STATE_FILE, PPOConfig, PPOTrainer, expert_checkpoints

    k = cfg.kinetix
    level = task_level(cfg.task.name)
    out = {}
    for s in k.expert_seeds:
        d = experts_root(cfg) / f"seed_{int(s)}"
        if (d / STATE_FILE).exists():
            reached = max(m["env_steps"] for _, m in expert_checkpoints(d))
            if reached >= int(k.expert_steps):  # long enough, whatever its PPO settings
                out[int(s)] = d
                continue
        pcfg = PPOConfig(level=level, seed=int(s), total_steps=int(k.expert_steps), num_envs=int(k.num_envs),
                         num_steps=int(k.rollout_steps), ckpt_every=int(k.ckpt_every),
                         num_minibatches=min(4, int(k.num_envs) * int(k.rollout_steps)),
                         noise_std=float(k.noise_std))
        trainer = PPOTrainer(pcfg, d, resume=True)
        if trainer.update < pcfg.num_updates:
            print(f"[remac-ft] training Kinetix expert {level} seed {s} to {pcfg.total_steps:,} steps -> {d}")
            trainer.train()
        out[int(s)] = d
    return out


def ensure_demos(cfg, d: Path) -> Path:
    """``d`` holding at least ``data.episodes`` demonstrations of the recipe's level."""
    from remac_ft.kinetix.demos import record_demos

    try:
        have = len(episode_files(d))
    except DatasetError:
        have = 0
    if have >= int(cfg.data.episodes):
        return d
    experts = ensure_experts(cfg)
    print(f"[remac-ft] dataset {d} has {have} of {cfg.data.episodes} episodes: recording from experts "
          f"{sorted(experts)}")
    m = record_demos(task_level(cfg.task.name), experts, d, int(cfg.data.episodes), seed=int(cfg.data.seed),
                     noise_std=float(cfg.kinetix.noise_std), min_solve_rate=float(cfg.kinetix.min_solve_rate),
                     num_envs=int(cfg.kinetix.demo_envs), task=cfg.task.name)
    print(f"[remac-ft] demos: {m['recorded_now']} recorded ({m['solved_now']} solved) in {m['wall_time_s']} s")
    return d
