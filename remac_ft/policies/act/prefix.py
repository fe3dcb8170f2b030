"""ACT's prefix input: what lets its decoder see the actions that will be executed anyway.

ACT's decoder queries are learned position embeddings with no action input, so under
inference delay "hold" can only overwrite rows < d after the fact, and the rows >= d
cannot be trained to *continue* the prefix. ``PrefixInput`` adds, to each decoder query,

    held_i * proj(prefix_i) + embed(1[i >= d])

where ``held_i = 1[i < d]``: the (normalized) prefix action of a held row, projected to
the model width, and a learned "held / to generate" vector per row (like the flow
backbone's mask embedding). Only rows < d read the prefix; rows >= d get the "to
generate" vector and learn about the prefix through the decoder's self-attention.

Both parts are zero-initialised, so a base trained without them computes exactly what it
computed before; REMAC trains them as a peft ``modules_to_save`` module (disabling the
adapter restores the zero copy, i.e. the frozen base; merging keeps the trained one).
"""

from __future__ import annotations

import torch
from torch import nn

from remac_ft.policies.base import delay_mask


class PrefixInput(nn.Module):
    def __init__(self, action_dim: int, dim: int):
        super().__init__()
        self.proj = nn.Linear(action_dim, dim)
        self.held_embed = nn.Embedding(2, dim)  # index 0: held prefix row, 1: row to generate
        for w in (self.proj.weight, self.proj.bias, self.held_embed.weight):
            nn.init.zeros_(w)

    def forward(self, prefix: torch.Tensor | None, delay: torch.Tensor | int | None, batch: int,
                chunk_size: int) -> torch.Tensor:
        """(B, P, dim) to add to the decoder queries. ``prefix`` (B, P, D) or None (no
        prefix: every row is "to generate"); ``delay`` an int, a (B,) tensor or None (= 0)."""
        dev = self.proj.weight.device
        if prefix is None or delay is None:
            delay = 0
        gen = delay_mask(delay.to(dev) if torch.is_tensor(delay) else int(delay), chunk_size, batch, device=dev)
        out = self.held_embed(gen.long())
        if prefix is None:
            return out
        if prefix.shape[:2] != (batch, chunk_size):
            raise ValueError(f"prefix must be (B, P, D) = ({batch}, {chunk_size}, D), got {tuple(prefix.shape)}")
        # zero the rows >= d *before* the projection: their values never enter the network
        held = (gen == 0)[..., None]
        projected = self.proj(torch.where(held, prefix.to(dev), torch.zeros((), device=dev)))
        return out + torch.where(held, projected, torch.zeros((), device=dev))
