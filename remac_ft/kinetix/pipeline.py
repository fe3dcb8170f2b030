"""The recipe pipeline's dataset step for Kinetix tasks: experts (trained when missing or
short), then demonstrations from their mixture.

``remac-ft fit recipe=flow_kinetix_<level>`` calls ``ensure_demos`` through
``remac_ft.training.common.ensure_dataset``; the ``kinetix.*`` recipe keys say where the
experts live, how long each trains (env steps), and which checkpoints qualify. An
expert that already reached ``kinetix.expert_steps`` is not touched; a shorter one is
continued from its last checkpoint (the PPO settings must then match). The study engine runs
the same steps as jobs (``train_expert`` per seed, then ``ensure_demos``).
"""

from __future__ import annotations

from pathlib import Path

from remac_ft.data.episodes import DatasetError, episode_files
from remac_ft.kinetix.files import expert_reached
from remac_ft.kinetix.levels import task_level


def experts_root(cfg) -> Path:
    if cfg.kinetix.experts_dir:
        return Path(cfg.kinetix.experts_dir)
    return Path("runs/kinetix_experts" + ("_smoke" if cfg.smoke else "")) / task_level(cfg.task.name)


def expert_path(cfg, seed: int) -> Path:
    return experts_root(cfg) / f"seed_{int(seed)}"


def expert_done(cfg, seed: int) -> bool:
    """The expert reached ``kinetix.expert_steps`` (whatever its PPO settings)."""
    return expert_reached(expert_path(cfg, seed)) >= int(cfg.kinetix.expert_steps)


def train_expert(cfg, seed: int) -> Path:
    """One expert of the recipe's level, trained (or continued) to ``kinetix.expert_steps``
    unless it is there already; an interrupted one resumes from its last checkpoint."""
    d = expert_path(cfg, seed)
    if expert_done(cfg, seed):
        return d
    from remac_ft.kinetix.ppo import PPOConfig, PPOTrainer

    k = cfg.kinetix
    level = task_level(cfg.task.name)
    pcfg = PPOConfig(level=level, seed=int(seed), total_steps=int(k.expert_steps), num_envs=int(k.num_envs),
                     num_steps=int(k.rollout_steps), ckpt_every=int(k.ckpt_every),
                     num_minibatches=min(4, int(k.num_envs) * int(k.rollout_steps)), noise_std=float(k.noise_std))
    trainer = PPOTrainer(pcfg, d, resume=True)
    if trainer.update < pcfg.num_updates:
        print(f"[remac-ft] training Kinetix expert {level} seed {seed} to {pcfg.total_steps:,} steps -> {d}")
        trainer.train()
    return d


def ensure_experts(cfg) -> dict[int, Path]:
    return {int(s): train_expert(cfg, int(s)) for s in cfg.kinetix.expert_seeds}


def demos_done(cfg, d: Path | None = None) -> bool:
    """``d`` (default the recipe's data directory) holds at least ``data.episodes`` episodes."""
    from remac_ft.training.common import data_dir

    try:
        have = len(episode_files(d or data_dir(cfg)))
    except DatasetError:
        have = 0
    return have >= int(cfg.data.episodes)


def ensure_demos(cfg, d: Path) -> Path:
    """``d`` holding at least ``data.episodes`` demonstrations of the recipe's level (the
    experts trained first where missing; an interrupted recording keeps what it wrote)."""
    from remac_ft.kinetix.demos import record_demos

    if demos_done(cfg, d):
        return d
    experts = ensure_experts(cfg)
    print(f"[remac-ft] dataset {d} is short of {cfg.data.episodes} episodes: recording from experts "
          f"{sorted(experts)}")
    m = record_demos(task_level(cfg.task.name), experts, d, int(cfg.data.episodes), seed=int(cfg.data.seed),
                     noise_std=float(cfg.kinetix.noise_std), min_solve_rate=float(cfg.kinetix.min_solve_rate),
                     num_envs=int(cfg.kinetix.demo_envs), task=cfg.task.name)
    print(f"[remac-ft] demos: {m['recorded_now']} recorded ({m['solved_now']} solved) in {m['wall_time_s']} s")
    return d
