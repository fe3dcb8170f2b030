"""Pieces every training command shares: the dataset (generated when missing), the
Lightning Trainer built from the recipe's ``trainer`` keys, and the logger."""

from __future__ import annotations

import os
import time
from pathlib import Path

import lightning as L
from lightning.pytorch.callbacks import ModelCheckpoint
from omegaconf import OmegaConf

from remac_ft.envs.layouts import data_obs
from remac_ft.data.episodes import DatasetError, episode_files, unreadable_reason
from remac_ft.training.resume import RngState


def resolved(cfg) -> dict:
    return OmegaConf.to_container(cfg, resolve=True)


def data_dir(cfg) -> Path:
    return Path(cfg.data.dir or f"data/{cfg.task.name}_{data_obs(cfg.task.obs)}")


def ensure_dataset(cfg) -> Path:
    """The recipe's dataset directory, as its task kind provides it (``remac_ft.tasks``)."""
    from remac_ft.tasks import task_kind

    return task_kind(cfg.task.name).ensure_dataset(cfg)


def ensure_generated(cfg) -> Path:
    """An ALOHA task's dataset directory, generated first if it is missing or short (HDF5
    only: a LeRobot dataset is read as it is, all its episodes)."""
    from remac_ft.data.dataset import dataset_format
    from remac_ft.data.generate import GenerateSpec, generate

    d = data_dir(cfg)
    if dataset_format(d, str(cfg.data.format)) == "lerobot":
        return d
    try:
        files = episode_files(d)
    except DatasetError:
        files = []
    have = len(files)
    for f in files:  # an unreadable episode is moved aside and generated again
        why = unreadable_reason(f)
        if why is not None:
            aside = f.with_name(f.name + ".unreadable")
            os.replace(f, aside)
            have -= 1
            print(f"[remac-ft] {f} is unreadable ({why}): moved to {aside.name}, generating a replacement")
    if have < int(cfg.data.episodes):
        print(f"[remac-ft] dataset {d} has {have} of {cfg.data.episodes} episodes: generating")
        spec = GenerateSpec.from_config(cfg)
        m = generate(spec, d)
        print(f"[remac-ft] demos: tried {len(m['tried'])}, kept {len(m['kept'])}")
    return d


def make_logger(cfg, run_dir: Path, name: str):
    kind = str(cfg.logger)
    if kind == "none":
        return False
    if kind == "csv":
        from lightning.pytorch.loggers import CSVLogger

        return CSVLogger(save_dir=str(run_dir), name=f"logs_{name}", version="")
    if kind == "wandb":
        from lightning.pytorch.loggers import WandbLogger

        os.environ.setdefault("WANDB_MODE", "offline")  # no account or network needed
        return WandbLogger(save_dir=str(run_dir), name=f"{cfg.name}-{name}", project="remac-ft")
    raise ValueError(f"logger must be csv, wandb or none, got {kind!r}")


def make_trainer(cfg, train_cfg, run_dir: Path, name: str, callbacks=(),
                 validates: bool = True) -> tuple[L.Trainer, Path]:
    """The Trainer and its checkpoint folder. Checkpoints (``step=N.ckpt``, ``last.ckpt``)
    are taken every ``val_every`` steps where the next step begins: after validation when
    the run ``validates`` (it draws random numbers), else after the training step; with
    ``RngState`` and a ``ResumableLoader`` a resume is then exact (remac_ft.training.resume)."""
    ckpt_dir = run_dir / f"lightning_{name}"
    every = max(1, int(train_cfg.val_every))
    # filename "{step}": Lightning prefixes the metric name itself (step=500.ckpt)
    when = {"save_on_train_epoch_end": False} if validates else {"every_n_train_steps": every}
    ckpt = ModelCheckpoint(dirpath=str(ckpt_dir), filename="{step}", save_last=True, save_top_k=1, **when)
    trainer = L.Trainer(
        max_steps=int(train_cfg.max_steps), max_epochs=-1,
        accelerator=cfg.trainer.accelerator, devices=cfg.trainer.devices, strategy=cfg.trainer.strategy,
        num_nodes=int(cfg.trainer.num_nodes), precision=cfg.trainer.precision,
        logger=make_logger(cfg, run_dir, name), callbacks=[ckpt, RngState(), *callbacks],
        val_check_interval=every, check_val_every_n_epoch=None, limit_val_batches=10,
        num_sanity_val_steps=0, log_every_n_steps=int(cfg.trainer.log_every_n_steps),
        gradient_clip_val=float(train_cfg.optim.grad_clip) or None,
        enable_model_summary=False, default_root_dir=str(run_dir),
    )
    return trainer, ckpt_dir


def resume_path(cfg, ckpt_dir: Path) -> str | None:
    last = ckpt_dir / "last.ckpt"
    if cfg.resume and last.exists():
        print(f"[remac-ft] resuming from {last}")
        return str(last)
    return None


class Stopwatch:
    def __enter__(self):
        self.t0 = time.time()
        return self

    def __exit__(self, *exc):
        self.seconds = time.time() - self.t0


def finetune_start(cfg, base_dir=None):
    """What every finetune of a base does first: seed, load the base (default RUN/base) in
    train mode and fingerprint it; (run_dir, base_dir, policy, stats, fingerprint)."""
    import lightning as L

    from remac_ft.checkpoint import load_policy, weights_fingerprint

    run_dir = Path(cfg.run_dir)
    base_dir = Path(base_dir or run_dir / "base")
    L.seed_everything(int(cfg.seed), workers=True, verbose=False)
    policy, stats, _ = load_policy(base_dir)
    fingerprint = weights_fingerprint(policy.state_dict())
    policy.train()
    return run_dir, base_dir, policy, stats, fingerprint
