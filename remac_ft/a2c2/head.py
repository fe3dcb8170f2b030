"""The A2C2 correction head: one small MLP evaluated once per executed action.

Input (normalized units): the latest observation's state vector, the base action about to
be executed, and that action's index in its chunk as ``[cos, sin](2 pi t / P)``; output: a
residual added to the base action. The last layer is zero-initialised, so an untrained
head leaves every action exactly as the base planned it (the frozen base is never changed).
The paper also feeds base-policy features; this head takes only what every policy in the
contract exposes (state, chunk, index), so it works on any ``ChunkPolicy``, a user's own
included.
"""

from __future__ import annotations

import math

import torch
from torch import nn


def index_features(index: torch.Tensor, chunk_size: int) -> torch.Tensor:
    """(B,) chunk positions -> (B, 2) ``[cos, sin](2 pi t / P)``."""
    ang = 2 * math.pi * index.float() / float(chunk_size)
    return torch.stack([torch.cos(ang), torch.sin(ang)], dim=-1)


class A2C2Head(nn.Module):
    def __init__(self, state_dim: int, action_dim: int, chunk_size: int, hidden: tuple[int, ...] = (256, 512)):
        super().__init__()
        if not hidden or any(int(w) < 1 for w in hidden):
            raise ValueError(f"a2c2.hidden must be a non-empty list of positive widths, got {list(hidden)}")
        self.state_dim, self.action_dim, self.chunk_size = int(state_dim), int(action_dim), int(chunk_size)
        self.hidden = tuple(int(w) for w in hidden)
        layers, width = [], self.state_dim + self.action_dim + 2
        for w in self.hidden:
            layers += [nn.Linear(width, w), nn.GELU()]
            width = w
        self.body = nn.Sequential(*layers)
        self.out = nn.Linear(width, self.action_dim)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def config(self) -> dict:
        return {"state_dim": self.state_dim, "action_dim": self.action_dim,
                "chunk_size": self.chunk_size, "hidden": list(self.hidden)}

    def forward(self, state: torch.Tensor, action: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        """The correction (B, D) for base ``action`` (B, D) at chunk position ``index`` (B,)."""
        x = torch.cat([state, action, index_features(index, self.chunk_size)], dim=-1)
        return self.out(self.body(x))

    def correct(self, state: torch.Tensor, action: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        """The corrected action: base action + correction."""
        return action + self(state, action, index)
