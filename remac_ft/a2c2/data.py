"""A2C2 training examples: a chunk's start observation (what the frozen policy plans the
chunk from), the observations along the chunk (what the head sees when each action is
executed) and the demonstration chunk (what the corrected actions should have been).

``A2C2Dataset`` is the base policy's ``ChunkDataset`` plus ``states_along`` (P, S): the
normalized state at steps t..t+P-1 (past the episode end, the last one; those rows are
flagged in ``is_pad`` and never drawn).
"""

from __future__ import annotations

import torch

from remac_ft.data.dataset import ChunkDataset


class A2C2Dataset(ChunkDataset):
    def __getitem__(self, i: int) -> dict:
        item = super().__getitem__(i)
        e, t = self.index[i]
        states = self.states[e]
        idx = torch.arange(t, t + self.P).clamp(max=len(states) - 1)
        item["states_along"] = states[idx]
        return item
