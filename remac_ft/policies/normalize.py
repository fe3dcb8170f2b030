"""Normalization statistics, computed on the training split and saved beside the weights.

Policies work in standardized units; ``Normalizer`` converts at the edges. The std has a
floor so that near-constant dimensions (a gripper that never moves in the demos) do not
blow up.
"""

from __future__ import annotations

import numpy as np
import torch

STD_FLOOR = 1e-2
KEYS = ("state_mean", "state_std", "action_mean", "action_std")


def compute_stats(states: np.ndarray, actions: np.ndarray, floor: float = STD_FLOOR) -> dict[str, torch.Tensor]:
    states = np.asarray(states, dtype=np.float64)
    actions = np.asarray(actions, dtype=np.float64)
    return {
        "state_mean": torch.tensor(states.mean(0), dtype=torch.float32),
        "state_std": torch.tensor(np.maximum(states.std(0), floor), dtype=torch.float32),
        "action_mean": torch.tensor(actions.mean(0), dtype=torch.float32),
        "action_std": torch.tensor(np.maximum(actions.std(0), floor), dtype=torch.float32),
    }


class Normalizer:
    def __init__(self, stats: dict[str, torch.Tensor]):
        missing = [k for k in KEYS if k not in stats]
        if missing:
            raise ValueError(f"normalization statistics lack {missing}")
        self.stats = {k: stats[k].float() for k in KEYS}

    def to(self, device) -> "Normalizer":
        self.stats = {k: v.to(device) for k, v in self.stats.items()}
        return self

    def state(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.stats["state_mean"]) / self.stats["state_std"]

    def action(self, a: torch.Tensor) -> torch.Tensor:
        return (a - self.stats["action_mean"]) / self.stats["action_std"]

    def unaction(self, a: torch.Tensor) -> torch.Tensor:
        return a * self.stats["action_std"] + self.stats["action_mean"]
