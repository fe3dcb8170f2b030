"""RemacModule: REMAC finetuning of any ChunkPolicy as a LightningModule (SPEC section 3).

One training step, per sample b of the batch:

1. d_b ~ U{q .. q_max}, q annealed from q_max to q_min (``prefix_mask``; else d_b = 0);
2. gamma_b ~ Bernoulli(sigma(progress)); for gamma_b = 0 the clean chunk is A~_b, the frozen
   base's own sample for the same observation (``curriculum``); A~ is computed only for
   those samples and, by default, cached per dataset index (the base is frozen, so A~ of
   an observation never changes; one draw of its sampling noise is kept);
3. u_hat from the adapted policy, u~ from the same module with the adapter disabled, both
   at the *same* input x (the noise of the first call is replayed);
4. L = lambda_m L_m + lambda_delta L_delta over m_d and the non-padded steps.

With every switch off (prefix_mask, curriculum, delta_loss = false) this is plain LoRA
finetuning with the ordinary loss: the paper's "+LoRA" baseline. ``remac.method=ttrtc``
replaces the step by training-time RTC's (``remac_ft.remac.ttrtc``); ``remac.method=ttrtc``
and ``remac.prefix_time=clean`` switch the policy to per-token time before LoRA wraps it.
"""

from __future__ import annotations

import contextlib

import lightning as L
import torch

from remac_ft.data.dataset import batch_obs
from remac_ft.policies.base import ChunkPolicy, delay_mask
from remac_ft.remac.gate import attach_gate
from remac_ft.remac.losses import delta_loss, keep_loss, masked_loss
from remac_ft.remac.lora import adapted_policy, missing_gradients, wrap_lora
from remac_ft.remac.delay_dist import UNIFORM, sample_training_delays
from remac_ft.remac.schedules import delay_interval, epoch_progress, sigma_at
from remac_ft.remac.ttrtc import METHOD as TTRTC, ttrtc_loss
from remac_ft.training.optim import build_optimizer


def _index(obs: dict, idx: torch.Tensor) -> dict:
    return {k: v[idx] for k, v in obs.items()}


class RemacModule(L.LightningModule):
    def __init__(self, policy: ChunkPolicy, remac_cfg, num_steps: int = 10, total_steps: int | None = None,
                 dataset_size: int | None = None, stats: dict | None = None):
        super().__init__()
        self.cfg = remac_cfg
        self.state_input = str(getattr(remac_cfg, "state_input", "measured") or "measured")
        self.stats = None if stats is None else {k: v.float() for k, v in stats.items()}
        if self.state_input != "measured" and self.stats is None:
            raise ValueError("remac.state_input=committed|delta needs the dataset's normalization stats")
        if not 0 <= int(remac_cfg.q_min) <= int(remac_cfg.q_max) < policy.chunk_size:
            raise ValueError(
                f"need 0 <= remac.q_min <= remac.q_max < chunk_size ({policy.chunk_size}); "
                f"got q_min={remac_cfg.q_min}, q_max={remac_cfg.q_max}"
            )
        if str(remac_cfg.prefix_input) not in ("clean", "noisy"):
            raise ValueError(f"remac.prefix_input must be clean or noisy, got {remac_cfg.prefix_input!r}")
        self.method = str(getattr(remac_cfg, "method", "remac"))
        prefix_time = str(getattr(remac_cfg, "prefix_time", "chunk"))
        if self.method not in ("remac", TTRTC) or prefix_time not in ("chunk", "clean"):
            raise ValueError(f"remac.method must be remac or ttrtc and remac.prefix_time chunk or clean; "
                             f"got {self.method!r}, {prefix_time!r}")
        if self.method == TTRTC or prefix_time == "clean":
            policy.enable_prefix_time()
        targets = list(remac_cfg.target_modules) if remac_cfg.target_modules else None
        gated = str(getattr(remac_cfg, "adapter_gate", "none")) == "mask"
        dropout = float(remac_cfg.lora_dropout)
        self.peft = wrap_lora(policy, remac_cfg.lora_rank, remac_cfg.lora_alpha, 0.0 if gated else dropout, targets,
                              mask_embedding=bool(remac_cfg.mask_embedding),
                              prefix_conditioning=bool(getattr(remac_cfg, "prefix_conditioning", False)),
                              init_b=str(getattr(remac_cfg, "lora_init_b", "zero")))
        # the released code's delay-gated adapter (remac_ft/remac/gate.py): its mask_proj
        # layers are trained beside the LoRA weights and saved beside the adapter
        self.gate = attach_gate(self.policy, bool(remac_cfg.mask_proj), dropout) if gated else None
        self.num_steps = int(num_steps)
        self.total_steps = int(total_steps or remac_cfg.train.max_steps)
        self.cache = None
        if bool(getattr(remac_cfg, "cache_self_cond", True)) and dataset_size and self.method != TTRTC:
            self.cache = torch.zeros(int(dataset_size), policy.chunk_size, policy.action_dim)
            self.cached = torch.zeros(int(dataset_size), dtype=torch.bool)
        self._checked_grads = False

    @property
    def policy(self) -> ChunkPolicy:
        return adapted_policy(self.peft)

    @contextlib.contextmanager
    def frozen_base(self):
        """The base policy: adapter disabled, eval mode (no dropout), no gradients."""
        was_training = self.policy.training
        self.policy.eval()
        try:
            with self.peft.disable_adapter(), torch.no_grad():
                yield self.policy
        finally:
            self.policy.train(was_training)

    def progress(self) -> float:
        return min(1.0, self.global_step / max(1, self.total_steps))

    def schedule_progress(self) -> float:
        """The progress the d and sigma schedules read (per epoch with remac.schedule_epochs)."""
        return epoch_progress(self.progress(), int(getattr(self.cfg, "schedule_epochs", 0)))

    # --- the pieces of one step ---------------------------------------------------------
    def base_samples(self, obs: dict, index: torch.Tensor | None) -> torch.Tensor:
        """A~ for these observations (cached per dataset index when possible)."""
        if self.cache is not None and index is not None:
            index = index.cpu()
            todo = (~self.cached[index]).nonzero().flatten()
            if len(todo):
                with self.frozen_base() as base:
                    a = base.predict_chunk(_index(obs, todo.to(obs["state"].device)), None, 0,
                                           method="none", num_steps=self.num_steps)
                self.cache[index[todo]] = a.detach().cpu()
                self.cached[index[todo]] = True
            return self.cache[index].to(obs["state"].device)
        with self.frozen_base() as base:
            return base.predict_chunk(obs, None, 0, method="none", num_steps=self.num_steps)

    def _delays(self, batch: int, progress: float, anneal: bool, device, rounding: str = "round") -> torch.Tensor:
        """d per sample: U{q..q_max}, or the measured delays of remac.delay_dist=FILE (remac/delay_dist.py)."""
        cfg = self.cfg
        return sample_training_delays(getattr(cfg, "delay_dist", UNIFORM) or UNIFORM, batch, progress,
                                      int(cfg.q_min), int(cfg.q_max), anneal=anneal, device=device,
                                      rounding=rounding)

    def compute_losses(self, batch: dict, use_cache: bool = True) -> tuple[torch.Tensor, dict]:
        """The loss of one batch. ``use_cache=False`` for batches that are not from the
        training set: the A~ cache is indexed by *training* example, and a validation
        batch's ``index`` counts validation examples (reading or filling the cache with
        it would pair observations with another example's A~)."""
        cfg = self.cfg
        if self.method == TTRTC:
            return ttrtc_loss(self.policy, batch, int(cfg.q_min), int(cfg.q_max), float(cfg.lambda_m),
                              delays=self._delays(len(batch["actions"]), 0.0, False, batch["actions"].device),
                              state_input=self.state_input, stats=self.stats)
        obs, actions, is_pad = batch_obs(batch), batch["actions"], batch["is_pad"]
        B, P, _ = actions.shape
        dev = actions.device
        progress = self.schedule_progress()
        rounding = "floor" if int(getattr(cfg, "schedule_epochs", 0)) > 0 else "round"
        logs: dict[str, float | torch.Tensor] = {}

        if cfg.prefix_mask:
            anneal = bool(cfg.anneal_delays)
            d = self._delays(B, progress, anneal, dev, rounding)
            logs["q"] = float(delay_interval(progress, int(cfg.q_min), int(cfg.q_max), anneal, rounding)[0])
        else:
            d = torch.zeros(B, dtype=torch.long, device=dev)
        logs["d_mean"] = d.float().mean()
        m_d = delay_mask(d, P)  # 1 where row >= d: the rows the loss trains

        clean = actions
        if cfg.curriculum:
            sigma = sigma_at(progress, str(cfg.sigma_schedule), float(cfg.sigma_warmup),
                             float(cfg.sigma_end), float(cfg.sigma_value),
                             float(getattr(cfg, "sigma_final", 0.0)), float(getattr(cfg, "sigma_hold", 0.0)))
            gamma = torch.rand(B, device=dev) < sigma
            self_idx = (~gamma).nonzero().flatten()
            if len(self_idx):
                index = batch.get("index") if use_cache else None
                a_tilde = self.base_samples(_index(obs, self_idx), index[self_idx] if index is not None else None)
                clean = actions.clone()
                a_tilde = a_tilde.to(actions.dtype)  # sg(): A~ carries no gradient
                if str(cfg.self_cond_rows) == "prefix":
                    # only the prefix input (rows < d) is the base's sample; rows >= d, which
                    # the loss trains, keep the ground truth as their clean end
                    prefix_rows = m_d[self_idx, :, None] == 0
                    clean[self_idx] = torch.where(prefix_rows, a_tilde, actions[self_idx])
                else:
                    clean[self_idx] = a_tilde
            logs["sigma"] = sigma
            logs["self_cond_frac"] = 1.0 - gamma.float().mean()

        prefix_d = d if cfg.prefix_mask else None
        terms = self.policy.training_terms(obs, actions, clean=clean, delay=prefix_d,
                                           prefix_input=str(cfg.prefix_input))
        mask = m_d * (~is_pad).float()
        L_m = masked_loss(terms.pred, terms.target, mask, terms.norm, robust=bool(getattr(cfg, "charbonnier", False)))
        loss = float(cfg.lambda_m) * L_m
        logs["L_m"] = L_m.detach()
        w_keep = float(getattr(cfg, "keep_loss", 0.0))
        if cfg.delta_loss or w_keep > 0:
            # u~: the frozen base (adapter off) at the same input x (the noise is replayed)
            with self.frozen_base() as base:
                base_terms = base.training_terms(obs, actions, clean=clean, delay=prefix_d,
                                                 prefix_input=str(cfg.prefix_input), noise=terms.noise)
        if cfg.delta_loss:
            L_delta = delta_loss(terms.pred, terms.target, base_terms.pred, mask, terms.norm)
            loss = loss + float(cfg.lambda_delta) * L_delta
            logs["L_delta"] = L_delta.detach()
        if w_keep > 0:
            L_keep = keep_loss(terms.pred, base_terms.pred, (1.0 - m_d) * (~is_pad).float())
            loss = loss + w_keep * L_keep
            logs["L_keep"] = L_keep.detach()
        if terms.extra is not None:  # ACT's beta*KL (its encoder is frozen: no gradient to LoRA)
            extra = terms.extra.mean()
            loss = loss + float(cfg.lambda_m) * extra
            logs["extra"] = extra.detach()
        return loss, logs

    # --- Lightning hooks ------------------------------------------------------------------
    def training_step(self, batch, batch_idx):
        loss, logs = self.compute_losses(batch)
        self.log("train/loss", loss, prog_bar=True)
        for k, v in logs.items():
            self.log(f"train/{k}", v, prog_bar=k in ("L_m", "sigma"))
        return loss

    def validation_step(self, batch, batch_idx):
        loss, logs = self.compute_losses(batch, use_cache=False)
        self.log("val/loss", loss, prog_bar=True, sync_dist=True)
        self.log("val/L_m", logs["L_m"], sync_dist=True)

    def on_after_backward(self):
        if self._checked_grads:
            return
        self._checked_grads = True
        missing = missing_gradients(self.peft)
        if missing:
            raise RuntimeError(
                f"{len(missing)} trainable LoRA parameters received no gradient in the first step "
                f"(e.g. {missing[:3]}): their modules are not on the loss path; fix remac.target_modules"
            )

    def configure_optimizers(self):
        params = list(self.peft.parameters()) + ([] if self.gate is None else list(self.gate.parameters()))
        return build_optimizer(params, self.cfg.train.optim, self.total_steps)

    def on_save_checkpoint(self, checkpoint):
        if self.cache is not None:  # A~ drawn so far: a resume must not redraw them (exact resume)
            checkpoint["remac_self_cond_cache"] = {"cache": self.cache, "cached": self.cached}

    def on_load_checkpoint(self, checkpoint):
        saved = checkpoint.get("remac_self_cond_cache")
        if self.cache is not None and saved is not None:
            if saved["cache"].shape != self.cache.shape:
                raise ValueError(
                    f"cannot resume: the checkpoint's A~ cache is {tuple(saved['cache'].shape)}, this run's "
                    f"{tuple(self.cache.shape)} (other data or chunk size); start a new run_dir"
                )
            self.cache.copy_(saved["cache"])
            self.cached.copy_(saved["cached"])

    def lora_state(self) -> dict[str, torch.Tensor]:
        return {k: v.detach().cpu() for k, v in self.peft.named_parameters() if v.requires_grad}
