"""Transformer building blocks shared by the policies.

Everything that carries weights is an explicit ``nn.Linear`` (attention projections
``q_proj``/``k_proj``/``v_proj``/``out_proj``, MLP ``fc1``/``fc2``) so that peft's LoRA
adapts it like any other linear layer and ``merge`` folds it back exactly. We avoid
``nn.MultiheadAttention`` (peft support is experimental; adapting ``out_proj`` silently
trains nothing) and ``nn.TransformerEncoderLayer`` (its eval fast path bypasses LoRA).

The adaLN blocks take one time per sequence or one per token (training-time RTC's clean
prefix rows carry their own time). Per-token modulation comes in two forms: the general
one (any times: computed once per distinct time and gathered) and the two-time one that
sampling and training actually use (every token has its sequence's time except some that
have one fixed time, e.g. "clean"): the fixed time's modulation is computed once by the
caller and each layer picks per token with one ``torch.where``, no gather, no sort.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class Attention(nn.Module):
    """Multi-head attention from four linear projections and SDPA.

    ``context=None`` is self-attention; otherwise queries come from ``x`` and keys/values
    from ``context`` (cross-attention).
    """

    def __init__(self, dim: int, num_heads: int, dropout: float = 0.0):
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"dim {dim} must be divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.dropout = dropout
        self.q_proj = nn.Linear(dim, dim)
        self.k_proj = nn.Linear(dim, dim)
        self.v_proj = nn.Linear(dim, dim)
        self.out_proj = nn.Linear(dim, dim)

    def _heads(self, x: torch.Tensor) -> torch.Tensor:
        b, n, _ = x.shape
        return x.view(b, n, self.num_heads, -1).transpose(1, 2)

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        ctx = x if context is None else context
        q, k, v = self._heads(self.q_proj(x)), self._heads(self.k_proj(ctx)), self._heads(self.v_proj(ctx))
        out = F.scaled_dot_product_attention(q, k, v, dropout_p=self.dropout if self.training else 0.0)
        b, _, n, _ = out.shape
        return self.out_proj(out.transpose(1, 2).reshape(b, n, -1))


class MLP(nn.Module):
    def __init__(self, dim: int, hidden: int, dropout: float = 0.0, out_dim: int | None = None):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, out_dim or dim)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.drop(F.gelu(self.fc1(x))))


class TransformerBlock(nn.Module):
    """Pre-norm block: self-attention, optional cross-attention (decoders), MLP."""

    def __init__(self, dim: int, num_heads: int, ffn_mult: int = 4, dropout: float = 0.0,
                 cross: bool = False):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.self_attn = Attention(dim, num_heads, dropout)
        self.cross = cross
        if cross:
            self.norm_cross = nn.LayerNorm(dim)
            self.cross_attn = Attention(dim, num_heads, dropout)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = MLP(dim, ffn_mult * dim, dropout)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        x = x + self.drop(self.self_attn(self.norm1(x)))
        if self.cross:
            if context is None:
                raise ValueError("a cross-attention block needs a context")
            x = x + self.drop(self.cross_attn(self.norm_cross(x), context))
        return x + self.drop(self.mlp(self.norm2(x)))


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """x (B, N, dim); shift/scale (B, dim) per sequence or (B, N, dim) per token."""
    return x * (1 + _per_token(scale)) + _per_token(shift)


def _per_token(v: torch.Tensor) -> torch.Tensor:
    return v[:, None] if v.dim() == 2 else v


def token_modulation(layer: nn.Linear, c: torch.Tensor | None, index: torch.Tensor | None = None,
                     fixed: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None] | None = None) -> torch.Tensor:
    """adaLN parameters ``layer(silu(c))``: (B, k dim) from c (B, dim) when ``index`` and
    ``fixed`` are None.

    ``index`` (B, N): c holds the embeddings of the U distinct times, index[b, n] says which
    time token n has; the result is (B, N, k dim), computed once per distinct time.
    ``fixed`` = (mask, const, mod): the two-time form. ``mask`` (B or 1, N, 1) bool marks the
    tokens that have one fixed time, ``const`` (1, k dim) is that time's ``layer(silu(.))``,
    precomputed; the other tokens have their sequence's time, whose modulation is ``mod``
    (B or 1, k dim) when precomputed too, else ``layer(silu(c))``. The result is (B, N, k dim)
    by one ``torch.where``: rows of the same layer's output the general form would gather
    (equal up to the rounding of a matmul over another batch)."""
    if fixed is not None:
        mask, const, mod = fixed
        if mod is None:
            mod = layer(F.silu(c))
        return torch.where(mask, const, mod[:, None])
    mod = layer(F.silu(c))
    return mod if index is None else F.embedding(index, mod)  # a row gather, cheaper than mod[index]


class AdaLNBlock(nn.Module):
    """DiT block with adaLN-Zero: the conditioning vector sets shift/scale/gate per branch.

    ``adaLN_modulation`` is zero-initialised so every block starts as the identity (DiT,
    Peebles & Xie 2023). It is a plain ``nn.Linear`` (SiLU is applied in ``forward``) so
    that LoRA target selection can exclude it by name.
    """

    def __init__(self, dim: int, num_heads: int, ffn_mult: int = 4, dropout: float = 0.0):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.attn = Attention(dim, num_heads, dropout)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.mlp = MLP(dim, ffn_mult * dim, dropout)
        self.adaLN_modulation = nn.Linear(dim, 6 * dim)
        nn.init.zeros_(self.adaLN_modulation.weight)
        nn.init.zeros_(self.adaLN_modulation.bias)

    def forward(self, x: torch.Tensor, c: torch.Tensor | None, index: torch.Tensor | None = None,
                fixed: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None] | None = None) -> torch.Tensor:
        """c (B, dim): one time per sequence. With ``index`` (B, N): per-token times, c (U, dim)
        the embeddings of the distinct times and index[b, n] the row of c token n has. With
        ``fixed`` (this block's (mask, const, mod)): the two-time form of ``token_modulation``
        (c may be None when ``mod`` is given)."""
        sh1, sc1, g1, sh2, sc2, g2 = token_modulation(self.adaLN_modulation, c, index, fixed).chunk(6, dim=-1)
        x = x + _per_token(g1) * self.attn(modulate(self.norm1(x), sh1, sc1))
        return x + _per_token(g2) * self.mlp(modulate(self.norm2(x), sh2, sc2))


def sinusoidal_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """(B,) float -> (B, dim) [cos | sin] features, as in DiT / diffusers."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    args = t.float()[:, None] * freqs[None]
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
    if dim % 2:
        emb = F.pad(emb, (0, 1))
    return emb


class TimestepEmbedding(nn.Module):
    """Sinusoidal features of a time in [0, 1] (scaled by ``scale``) followed by an MLP.

    The policies store it as ``time_embed``; LoRA leaves it alone (paper, Kinetix setup).
    """

    def __init__(self, dim: int, freq_dim: int = 256, scale: float = 1000.0):
        super().__init__()
        self.freq_dim = freq_dim
        self.scale = scale
        self.fc1 = nn.Linear(freq_dim, dim)
        self.fc2 = nn.Linear(dim, dim)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.silu(self.fc1(sinusoidal_embedding(t * self.scale, self.freq_dim))))
