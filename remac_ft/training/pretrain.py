"""`remac-ft pretrain`: train the base policy that REMAC later finetunes."""

from __future__ import annotations

from pathlib import Path

import lightning as L

from remac_ft.checkpoint import save_policy
from remac_ft.data.dataset import ChunkDataModule
from remac_ft.policies.registry import build_policy, policy_class
from remac_ft.tasks import task_kind
from remac_ft.training.common import Stopwatch, make_trainer, resolved, resume_path
from remac_ft.training.module import PolicyTrainingModule


def policy_kwargs(cfg) -> tuple[str, dict]:
    """(policy type, its config fields): the section without ``type`` and ``module``."""
    p = dict(cfg.policy)
    p.pop("module", None)
    return p.pop("type"), p


def chunk_size_of(cfg) -> int:
    ptype, kw = policy_kwargs(cfg)
    return int(policy_class(ptype).config_class.from_dict(kw).chunk_size)


def make_datamodule(cfg, train_cfg, stats=None, chunk_size: int | None = None) -> ChunkDataModule:
    """The chunk batches of the recipe's dataset, read as its task kind reads it (``remac_ft.tasks``)."""
    kind = task_kind(cfg.task.name)
    directory = kind.ensure_dataset(cfg)
    eps, cameras = kind.load(cfg, directory, tuple(cfg.task.cameras), tuple(cfg.task.image_size))
    return ChunkDataModule(
        directory, cfg.task.obs, chunk_size or chunk_size_of(cfg), int(train_cfg.batch_size),
        cameras=cameras, image_size=tuple(cfg.task.image_size),
        val_fraction=float(cfg.data.val_fraction), split_seed=int(cfg.data.split_seed),
        num_workers=int(train_cfg.num_workers), seed=int(cfg.seed), stats=stats,
        fmt=str(cfg.data.format), task=str(cfg.task.name), episodes=eps,
    )


def run_pretrain(cfg) -> Path:
    """Train the base policy of ``cfg`` and write ``<run_dir>/base`` (a policy checkpoint)."""
    run_dir = Path(cfg.run_dir)
    L.seed_everything(int(cfg.seed), workers=True, verbose=False)
    dm = make_datamodule(cfg, cfg.pretrain)
    ptype, kw = policy_kwargs(cfg)
    policy = build_policy(ptype, kw, dm.shape_meta)
    module = PolicyTrainingModule(policy, cfg.pretrain, int(cfg.pretrain.max_steps))
    trainer, ckpt_dir = make_trainer(cfg, cfg.pretrain, run_dir, "pretrain", validates=dm.val_set is not None)
    n_params = sum(p.numel() for p in policy.parameters())
    print(f"[remac-ft] pretrain {ptype} ({n_params / 1e6:.2f} M parameters) on {dm.directory} "
          f"({len(dm.train_idx)} train / {len(dm.val_idx)} val episodes) for {cfg.pretrain.max_steps} steps")
    with Stopwatch() as sw:
        trainer.fit(module, datamodule=dm, ckpt_path=resume_path(cfg, ckpt_dir), weights_only=True)
    out = run_dir / "base"
    layout = task_kind(cfg.task.name).layout(cfg)  # what a served robot must send (task.name=dataset)
    if trainer.is_global_zero:
        steps = int(trainer.global_step)
        stats = {"wall_time_s": round(sw.seconds, 1), "steps": steps,
                 "samples_per_s": round(steps * int(cfg.pretrain.batch_size) / max(sw.seconds, 1e-9), 1),
                 "parameters": n_params}
        save_policy(out, policy, dm.stats, recipe=resolved(cfg), state_dict=module.final_state_dict(),
                    extra={"data_seeds": dm.data_seeds, "data_dir": str(dm.directory), "train_stats": stats,
                           **({"layout": layout} if layout is not None else {})})
        print(f"[remac-ft] base policy written to {out} ({stats})")
    return out
