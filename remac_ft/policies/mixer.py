"""An MLP-Mixer denoiser backbone (``policy.backbone=mixer``): the network RTC's and the REMAC
authors' Kinetix code trains (channel 256, channel hidden 512, token hidden 64, 4 layers).

Each action row is the noisy action concatenated with the raw state (``RawState``: the
mixer takes state observations only); an in-projection, then blocks of token mixing (an MLP
across the P rows, per channel) and channel mixing (an MLP per row), each modulated by the
time through adaLN-Zero; a final adaLN and a linear head. It has the transformer backbone's
interface (``obs_encoder``, ``forward(x, obs_tokens, t, token_mask, token_t, fixed)``,
``fixed_time_steps``, ``mask_embed``), so flow and diffusion, LoRA, prefix-held sampling,
per-token time and the delay-gated adapter work on it unchanged. The per-row layers are
``in_proj``, ``channel_in/out`` and ``head``; the token-mixing layers mix rows and keep an
ungated adapter, as in the released code.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from remac_ft.policies.base import ShapeMeta
from remac_ft.policies.layers import TimestepEmbedding, modulate


class RawState(nn.Module):
    """The normalized state as one conditioning 'token' (B, 1, S): the mixer concatenates it to every row."""

    def __init__(self, shape_meta: ShapeMeta):
        super().__init__()
        if shape_meta.cameras:
            raise ValueError("policy.backbone=mixer takes state observations only (the released Kinetix "
                             "network); use the transformer backbone for cameras")
        self.state_dim = int(shape_meta.state_dim)

    def forward(self, obs: dict) -> torch.Tensor:
        return obs["state"][:, None]


@dataclass(frozen=True)
class TokenTimes:
    """Per-token time in its two-time form for the mixer (no precomputed modulation)."""

    time: float
    rows: torch.Tensor  # (B or 1, P) bool
    step_time: float | None = None

    def token_times(self, t: torch.Tensor) -> torch.Tensor:
        if self.step_time is not None:
            t = torch.full_like(t, self.step_time)
        return torch.where(self.rows, torch.tensor(self.time, dtype=t.dtype, device=t.device), t[:, None])


class MixerBlock(nn.Module):
    def __init__(self, tokens: int, token_hidden: int, dim: int, channel_hidden: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.token_in = nn.Linear(tokens, token_hidden, bias=False)
        self.token_out = nn.Linear(token_hidden, tokens, bias=False)
        self.channel_in = nn.Linear(dim, channel_hidden, bias=False)
        self.channel_out = nn.Linear(channel_hidden, dim, bias=False)
        self.adaLN_modulation = nn.Linear(dim, 6 * dim)
        nn.init.zeros_(self.adaLN_modulation.weight)
        nn.init.zeros_(self.adaLN_modulation.bias)

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """x (B, P, dim); c (B, dim) per chunk or (B, P, dim) per token."""
        mods = self.adaLN_modulation(F.silu(c))
        if mods.dim() == 2:
            mods = mods[:, None]
        sh1, sc1, g1, sh2, sc2, g2 = mods.chunk(6, dim=-1)
        h = modulate(self.norm1(x), sh1, sc1).transpose(1, 2)
        x = x + g1 * self.token_out(F.gelu(self.token_in(h))).transpose(1, 2)
        h = modulate(self.norm2(x), sh2, sc2)
        return x + g2 * self.channel_out(F.gelu(self.channel_in(h)))


class MixerBackbone(nn.Module):
    def __init__(self, cfg, shape_meta: ShapeMeta):
        super().__init__()
        dim, p = int(cfg.dim), int(cfg.chunk_size)
        self.obs_encoder = RawState(shape_meta)
        self.in_proj = nn.Linear(shape_meta.action_dim + shape_meta.state_dim, dim)
        self.time_embed = TimestepEmbedding(dim)
        self.blocks = nn.ModuleList(MixerBlock(p, int(cfg.mixer_token_hidden), dim, int(cfg.mixer_channel_hidden))
                                    for _ in range(int(cfg.num_layers)))
        self.final_norm = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.final_adaLN_modulation = nn.Linear(dim, 2 * dim)
        nn.init.zeros_(self.final_adaLN_modulation.weight)
        nn.init.zeros_(self.final_adaLN_modulation.bias)
        self.head = nn.Linear(dim, shape_meta.action_dim)
        self.mask_embed = None
        if cfg.mask_embedding:
            self.mask_embed = nn.Embedding(2, dim)
            nn.init.zeros_(self.mask_embed.weight)

    def fixed_time_steps(self, time: float, rows: torch.Tensor, num_obs_tokens: int,
                         step_times: list[float] | None):
        if step_times is None:
            return TokenTimes(float(time), rows)
        return [TokenTimes(float(time), rows, float(s)) for s in step_times]

    def forward(self, x: torch.Tensor, obs_tokens: torch.Tensor, t: torch.Tensor,
                token_mask: torch.Tensor | None = None, token_t: torch.Tensor | None = None,
                fixed: TokenTimes | None = None) -> torch.Tensor:
        """x (B, P, D) noisy chunk, obs_tokens (B, 1, S) the raw state, t (B,) -> (B, P, D)."""
        b, p = x.shape[:2]
        if fixed is not None:
            if token_t is not None:
                raise ValueError("pass token_t (any per-token times) or fixed (the two-time form), not both")
            token_t = fixed.token_times(t)
        h = self.in_proj(torch.cat([x, obs_tokens.expand(b, p, -1)], dim=-1))
        if self.mask_embed is not None:
            m = torch.ones(x.shape[:2], device=x.device) if token_mask is None else token_mask
            h = h + self.mask_embed(m.long())
        if token_t is None:
            c = self.time_embed(t)
        else:
            if token_t.shape != x.shape[:2]:
                raise ValueError(f"token_t must be (B, P) = {tuple(x.shape[:2])}, got {tuple(token_t.shape)}")
            c = self.time_embed(token_t.flatten()).view(b, p, -1)
        for blk in self.blocks:
            h = blk(h, c)
        mods = self.final_adaLN_modulation(F.silu(c))
        shift, scale = (mods[:, None] if mods.dim() == 2 else mods).chunk(2, dim=-1)
        return self.head(modulate(self.final_norm(h), shift, scale))

    @staticmethod
    def gate_layout(names) -> dict[str, str]:
        """Per-row layers among ``names`` (module names under the policy's ``net.``)."""
        rows = ("net.in_proj", "net.head")
        return {n: "rows" for n in names
                if n in rows or (n.startswith("net.blocks.") and n.rsplit(".", 1)[-1] in ("channel_in", "channel_out"))}
