"""Training the A2C2 head against a frozen policy (``remac-ft fit remac.method=a2c2``).

For each training example the frozen policy plans a chunk A from the chunk's *start*
observation o_t (sampled once per example and cached: the policy is frozen); a chunk
position k is drawn uniformly among the non-padded ones; the head sees the observation
o_{t+k} (the latest one when entry k is executed), A_k and k, and regresses the residual
(demonstration action - A_k) with MSE (normalized units). ``a2c2.state_noise`` > 0 adds
Gaussian noise of that std (normalized units) to the head's state input in training steps only
(never in validation or at execution): the regression then averages the residual over a ball
of states, which bounds how strongly the correction feeds back on the current state (ACT's
closed-loop failure, docs/results/peers_a2c2.md). The paper's recipe (AdamW lr 1e-4,
weight decay 1e-3, warm-up 500, clip 5, batch 512, 16 epochs) is the ``a2c2`` section's
default. The policy's chunks are sampled without a prefix (its naive chunk) for every policy,
the finetunes included: a prefix would need the previous chunk, i.e. a rollout.

``a2c2.on`` picks the policy: ``base`` (method ``a2c2``), ``remac`` (``remac+a2c2``: the head
trained on the REMAC finetune's chunks) or ``ttrtc`` (``ttrtc+a2c2``).
"""

from __future__ import annotations

import math
from pathlib import Path

import lightning as L
import torch
from omegaconf import OmegaConf

from remac_ft.a2c2.data import A2C2Dataset
from remac_ft.a2c2.head import A2C2Head
from remac_ft.a2c2.store import METHOD_OF, head_dir, save_head
from remac_ft.checkpoint import CONFIG_FILE, CheckpointError, policy_fingerprint
from remac_ft.data.dataset import batch_obs, extend_splits
from remac_ft.training.common import Stopwatch, make_trainer, resolved, resume_path
from remac_ft.training.optim import build_optimizer

def draw_index(is_pad: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """A uniformly drawn non-padded chunk position per example (B,)."""
    n_valid = (~is_pad).sum(1).clamp(min=1)
    u = torch.rand(len(is_pad), generator=generator, device=is_pad.device)
    return (u * n_valid).long().clamp(max=is_pad.shape[1] - 1)


def a2c2_targets(batch: dict, chunks: torch.Tensor, k: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """(state o_{t+k}, base action A_k, target demo_k - A_k) for positions ``k`` (B,)."""
    rows = torch.arange(len(k), device=k.device)
    base_a = chunks[rows, k]
    return batch["states_along"][rows, k], base_a, batch["actions"][rows, k] - base_a


class A2C2Module(L.LightningModule):
    """The head trains; the policy is frozen and held outside the module's state (its
    weights stay out of the Lightning checkpoints)."""

    def __init__(self, head: A2C2Head, policy, train_cfg, total_steps: int, num_steps: int | None = None,
                 seed: int = 0, state_noise: float = 0.0):
        super().__init__()
        self.head = head
        self._policy = [policy.eval().requires_grad_(False)]
        self.train_cfg = train_cfg
        self.total_steps = int(total_steps)
        self.num_steps = num_steps
        self.seed = int(seed)
        self.state_noise = float(state_noise)
        # one cache per split: a batch's "index" counts the examples of its own split
        self.cache: dict[int, torch.Tensor] = {}
        self.val_cache: dict[int, torch.Tensor] = {}

    @torch.no_grad()
    def policy_chunks(self, batch: dict, cache: dict | None = None) -> torch.Tensor:
        """The frozen policy's chunk for every example, from the chunk's start observation."""
        cache = self.cache if cache is None else cache
        idx = [int(i) for i in batch["index"]]
        todo = [n for n, i in enumerate(idx) if i not in cache]
        if todo:
            obs = {k: v[todo] for k, v in batch_obs(batch).items()}
            g = torch.Generator(device=batch["state"].device).manual_seed(self.seed * 1_000_003 + idx[todo[0]])
            out = self._policy[0].predict_chunk(obs, None, 0, method="none", num_steps=self.num_steps, generator=g)
            for row, n in enumerate(todo):
                cache[idx[n]] = out[row].detach().cpu()
        return torch.stack([cache[i] for i in idx]).to(batch["state"].device)

    def loss(self, batch: dict, cache: dict | None = None, state_noise: float = 0.0) -> torch.Tensor:
        chunks = self.policy_chunks(batch, cache)
        k = draw_index(batch["is_pad"])
        state, base_a, target = a2c2_targets(batch, chunks, k)
        if state_noise > 0:
            state = state + state_noise * torch.randn_like(state)
        return torch.nn.functional.mse_loss(self.head(state, base_a, k), target)

    def training_step(self, batch, batch_idx):
        loss = self.loss(batch, state_noise=self.state_noise)
        self.log("train/loss", loss, prog_bar=True)
        return loss

    def validation_step(self, batch, batch_idx):
        self.log("val/loss", self.loss(batch, self.val_cache), prog_bar=True)

    def configure_optimizers(self):
        return build_optimizer(self.head.parameters(), self.train_cfg.optim, self.total_steps)

    # the policy's chunks drawn so far travel with the checkpoint: a resume does not redraw them
    def on_save_checkpoint(self, checkpoint):
        for key, cache in (("a2c2_cache", self.cache), ("a2c2_val_cache", self.val_cache)):
            if cache:
                idx = sorted(cache)
                checkpoint[key] = {"index": torch.tensor(idx), "chunks": torch.stack([cache[i] for i in idx])}

    def on_load_checkpoint(self, checkpoint):
        for key, cache in (("a2c2_cache", self.cache), ("a2c2_val_cache", self.val_cache)):
            saved = checkpoint.get(key)
            if saved is not None:
                cache.clear()
                cache.update({int(i): c for i, c in zip(saved["index"], saved["chunks"])})


def _policy_for(run_dir: Path, on: str):
    """(policy, stats) of role ``on`` in the run, as evaluation loads it (merged finetunes)."""
    from remac_ft.runs import load_run

    run = load_run(run_dir)
    entry = getattr(run, on)
    if entry is None:
        how = {"base": "remac-ft pretrain recipe=NAME", "remac": "remac-ft fit recipe=NAME",
               "ttrtc": "remac-ft fit recipe=NAME remac.method=ttrtc"}[on]
        raise CheckpointError(f"a2c2.on={on}: {run_dir} has no {on} policy to train the head on; "
                              f"make it first with `{how} run_dir={run_dir}`")
    return entry


def run_a2c2(cfg) -> Path:
    """Train the A2C2 head on the chunks of the run's ``a2c2.on`` policy; writes RUN/a2c2/<on>."""
    from remac_ft.training.pretrain import make_datamodule

    run_dir = Path(cfg.run_dir)
    on = str(cfg.a2c2.on)
    out = head_dir(run_dir, on)
    if not (run_dir / "base" / CONFIG_FILE).exists():
        raise CheckpointError(f"{run_dir} has no base policy: `remac-ft fit` pretrains it first")
    policy, stats = _policy_for(run_dir, on)
    L.seed_everything(int(cfg.seed), workers=True, verbose=False)
    tc = cfg.a2c2.train
    dm = make_datamodule(cfg, tc, stats=stats, chunk_size=policy.chunk_size)
    extend_splits(dm, A2C2Dataset)
    per_epoch = max(1, len(dm.train_set) // int(tc.batch_size))
    steps = int(tc.max_steps) if int(tc.max_steps) > 0 else int(cfg.a2c2.epochs) * per_epoch
    tc = OmegaConf.merge(tc, {"max_steps": steps, "val_every": min(int(tc.val_every), steps)})
    sm = policy.shape_meta
    head = A2C2Head(sm.state_dim, sm.action_dim, policy.chunk_size, tuple(cfg.a2c2.hidden))
    n_params = sum(p.numel() for p in head.parameters())
    module = A2C2Module(head, policy, tc, steps, num_steps=int(cfg.sampling.num_steps), seed=int(cfg.seed),
                        state_noise=float(cfg.a2c2.state_noise))
    print(f"[remac-ft] A2C2 head on the {on} policy: {n_params} parameters, {steps} steps "
          f"({math.ceil(steps / per_epoch)} epochs of {per_epoch})")
    trainer, ckpt_dir = make_trainer(cfg, tc, run_dir, f"a2c2_{on}", validates=dm.val_set is not None)
    with Stopwatch() as sw:
        trainer.fit(module, datamodule=dm, ckpt_path=resume_path(cfg, ckpt_dir), weights_only=True)
    if trainer.is_global_zero:
        metrics = {"wall_time_s": round(sw.seconds, 1), "steps": int(trainer.global_step),
                   "parameters": n_params, "policy_parameters": sum(p.numel() for p in policy.parameters())}
        save_head(out, head, stats, on, policy_fingerprint(policy), metrics, resolved(cfg))
        print(f"[remac-ft] A2C2 head written to {out} ({metrics['wall_time_s']} s); evaluated as `{METHOD_OF[on]}`")
    return out
