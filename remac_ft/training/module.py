"""The LightningModule that trains a base policy (the model stays a plain nn.Module)."""

from __future__ import annotations

import lightning as L
import torch

from remac_ft.data.dataset import batch_obs
from remac_ft.policies.base import ChunkPolicy, residual
from remac_ft.training.losses import masked_mean
from remac_ft.training.optim import build_optimizer


def base_loss(policy: ChunkPolicy, batch: dict) -> tuple[torch.Tensor, dict]:
    """The policy's ordinary loss: residual over non-padded steps (+ ACT's beta*KL)."""
    terms = policy.training_terms(batch_obs(batch), batch["actions"])
    valid = (~batch["is_pad"]).float()
    rec = masked_mean(residual(terms.pred, terms.target, terms.norm), valid)
    loss = rec
    logs = {"rec": rec.detach()}
    if terms.extra is not None:
        extra = terms.extra.mean()
        loss = loss + extra
        logs["extra"] = extra.detach()
    for k, v in terms.logs.items():
        logs[k] = v.detach().mean()
    return loss, logs


class PolicyTrainingModule(L.LightningModule):
    def __init__(self, policy: ChunkPolicy, train_cfg, total_steps: int):
        super().__init__()
        self.policy = policy
        self.train_cfg = train_cfg
        self.total_steps = int(total_steps)
        self.use_ema = bool(train_cfg.ema)
        self.ema_decay = float(train_cfg.ema_decay)
        self.ema: dict[str, torch.Tensor] | None = None

    def training_step(self, batch, batch_idx):
        loss, logs = base_loss(self.policy, batch)
        self.log("train/loss", loss, prog_bar=True)
        for k, v in logs.items():
            self.log(f"train/{k}", v)
        return loss

    def validation_step(self, batch, batch_idx):
        loss, _ = base_loss(self.policy, batch)
        self.log("val/loss", loss, prog_bar=True, sync_dist=True)

    def configure_optimizers(self):
        return build_optimizer(self.policy.parameters(), self.train_cfg.optim, self.total_steps)

    # --- exponential moving average of the weights (optional) -------------------------
    @torch.no_grad()
    def on_train_batch_end(self, outputs, batch, batch_idx):
        if not self.use_ema:
            return
        sd = self.policy.state_dict()
        if self.ema is None:
            self.ema = {k: v.detach().clone() for k, v in sd.items()}
            return
        for k, v in sd.items():
            if v.dtype.is_floating_point:
                self.ema[k].mul_(self.ema_decay).add_(v.detach(), alpha=1 - self.ema_decay)
            else:
                self.ema[k].copy_(v)

    def on_save_checkpoint(self, checkpoint):
        if self.ema is not None:
            checkpoint["ema"] = self.ema

    def on_load_checkpoint(self, checkpoint):
        if "ema" in checkpoint:
            self.ema = checkpoint["ema"]

    def final_state_dict(self) -> dict:
        """The weights to export: the EMA copy when EMA is on."""
        return self.ema if self.ema is not None else self.policy.state_dict()
