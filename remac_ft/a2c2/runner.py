"""The A2C2 head in the robot's units: numpy state and actions in, corrected actions out.

One batched call per control step for every episode executing an action that step; the
policy's normalization statistics convert at the edges (as ``PolicyRunner`` does for the
policy), so the correction is learned and applied in normalized units.
"""

from __future__ import annotations

import numpy as np
import torch

from remac_ft.a2c2.head import A2C2Head
from remac_ft.policies.normalize import Normalizer


class HeadRunner:
    def __init__(self, head: A2C2Head, stats: dict, on: str = "base", device: str = "cpu"):
        self.head = head.to(device).eval()
        self.norm = Normalizer(stats).to(device)
        self.on = on
        self.device = device

    @property
    def chunk_size(self) -> int:
        return self.head.chunk_size

    @torch.no_grad()
    def correct(self, obs: dict, actions: np.ndarray, index: np.ndarray) -> np.ndarray:
        """``obs["state"]`` (B, S) the latest observation, ``actions`` (B, D) the base's
        actions about to be executed, ``index`` (B,) their positions in their chunks."""
        s = self.norm.state(torch.as_tensor(np.asarray(obs["state"]), dtype=torch.float32, device=self.device))
        a = self.norm.action(torch.as_tensor(np.asarray(actions), dtype=torch.float32, device=self.device))
        i = torch.as_tensor(np.asarray(index), dtype=torch.long, device=self.device)
        return self.norm.unaction(self.head.correct(s, a, i)).cpu().numpy()
