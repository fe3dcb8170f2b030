"""The VLASH finetune (``remac-ft fit remac.method=vlash``): LoRA on the base (the same
``wrap_lora`` REMAC uses, ``remac.lora_*`` keys), the policy's own loss on offset batches
(``remac_ft.vlash.offsets``), o ~ U{0..remac.q_max} (the delays it is trained for), trained
with ``remac.train``. The output is ``RUN/vlash`` in REMAC's adapter layout with
``remac.method: vlash``; evaluation runs it as the method ``vlash``."""

from __future__ import annotations

from pathlib import Path

import lightning as L
import torch
from omegaconf import OmegaConf

from remac_ft.data.dataset import ChunkDataset, extend_splits
from remac_ft.remac.export import VLASH_DIR, save_remac
from remac_ft.remac.lora import adapted_policy, trainable_fraction, wrap_lora
from remac_ft.training.common import Stopwatch, finetune_start, make_trainer, resolved, resume_path
from remac_ft.training.module import base_loss
from remac_ft.training.optim import build_optimizer
from remac_ft.vlash.offsets import offset_batch, proprio_dims


class VlashDataset(ChunkDataset):
    """ChunkDataset plus the actions t..t+o_max+P-1 (``actions_long``, ``is_pad_long``)."""

    o_max = 0

    def __getitem__(self, i: int) -> dict:
        item = super().__getitem__(i)
        e, t = self.index[i]
        acts = self.actions[e]
        idx = torch.arange(t, t + self.o_max + self.P)
        item["actions_long"] = acts[idx.clamp(max=len(acts) - 1)]
        item["is_pad_long"] = idx >= len(acts)
        return item


def draw_offsets(is_pad_long: torch.Tensor, o_max: int) -> torch.Tensor:
    """o ~ U{0..o_max} per example, capped so the chunk starts inside the episode."""
    o = torch.randint(0, int(o_max) + 1, (len(is_pad_long),), device=is_pad_long.device)
    last = (~is_pad_long).sum(1) - 1
    return torch.minimum(o, last.clamp(min=0))


class VlashModule(L.LightningModule):
    def __init__(self, policy, remac_cfg, stats: dict, total_steps: int):
        super().__init__()
        proprio_dims(policy.shape_meta.state_dim, policy.action_dim)
        self.cfg = remac_cfg
        self.o_max = int(remac_cfg.q_max)
        if not 0 <= self.o_max < policy.chunk_size:
            raise ValueError(f"remac.q_max (VLASH's o_max) must be in [0, chunk_size); got {self.o_max}")
        targets = list(remac_cfg.target_modules) if remac_cfg.target_modules else None
        self.peft = wrap_lora(policy, remac_cfg.lora_rank, remac_cfg.lora_alpha, remac_cfg.lora_dropout, targets)
        self.stats = {k: v.float() for k, v in stats.items()}
        self.total_steps = int(total_steps)

    def loss(self, batch: dict) -> torch.Tensor:
        stats = {k: v.to(batch["state"].device) for k, v in self.stats.items()}
        o = draw_offsets(batch["is_pad_long"], self.o_max)
        policy = adapted_policy(self.peft)
        batch = offset_batch(batch, o, stats, policy.chunk_size, str(self.cfg.vlash_state))
        return base_loss(policy, batch)[0]

    def training_step(self, batch, batch_idx):
        loss = self.loss(batch)
        self.log("train/loss", loss, prog_bar=True)
        return loss

    def validation_step(self, batch, batch_idx):
        self.log("val/loss", self.loss(batch), prog_bar=True)

    def configure_optimizers(self):
        return build_optimizer(self.peft.parameters(), self.cfg.train.optim, self.total_steps)


def run_vlash(cfg, base_dir: Path | None = None) -> Path:
    """VLASH-finetune the base at ``base_dir`` (default RUN/base); writes RUN/vlash."""
    from remac_ft.training.pretrain import make_datamodule

    run_dir, base_dir, policy, stats, fingerprint = finetune_start(cfg, base_dir)
    tc = cfg.remac.train
    dm = make_datamodule(cfg, tc, stats=stats, chunk_size=policy.chunk_size)
    extend_splits(dm, VlashDataset, o_max=int(cfg.remac.q_max))
    module = VlashModule(policy, cfg.remac, stats, int(tc.max_steps))
    n_train, n_total = trainable_fraction(module.peft)
    print(f"[remac-ft] VLASH finetune of {base_dir}: offsets 0..{cfg.remac.q_max}, state input "
          f"{cfg.remac.vlash_state}, {n_train} trainable of "
          f"{n_total} parameters, {tc.max_steps} steps")
    trainer, ckpt_dir = make_trainer(cfg, tc, run_dir, VLASH_DIR, validates=dm.val_set is not None)
    with Stopwatch() as sw:
        trainer.fit(module, datamodule=dm, ckpt_path=resume_path(cfg, ckpt_dir), weights_only=True)
    out = run_dir / VLASH_DIR
    if trainer.is_global_zero:
        steps = int(trainer.global_step)
        metrics = {"wall_time_s": round(sw.seconds, 1), "steps": steps, "trainable_parameters": n_train,
                   "total_parameters": n_total, "trainable_fraction": n_train / n_total}
        save_remac(out, module.peft, stats, base_dir, fingerprint,
                   remac_cfg={**OmegaConf.to_container(cfg.remac, resolve=True), "method": "vlash"},
                   sampling_cfg=OmegaConf.to_container(cfg.sampling, resolve=True),
                   metrics=metrics, recipe=resolved(cfg))
        print(f"[remac-ft] VLASH adapter written to {out} ({metrics['wall_time_s']} s)")
    return out
