"""Raw-units inference around a policy: numpy observations in, numpy actions out.

The executor and the real-time runner speak the robot's units; the policy speaks
normalized units. ``PolicyRunner`` converts both ways, holds the prefix in raw units and
runs one batched call per decision step.
"""

from __future__ import annotations

import numpy as np
import torch

from remac_ft.policies.base import ChunkPolicy
from remac_ft.policies.normalize import Normalizer


class PolicyRunner:
    def __init__(self, policy: ChunkPolicy, stats: dict, device: str = "cpu"):
        self.policy = policy.to(device).eval()
        self.norm = Normalizer(stats).to(device)
        self.device = device

    @property
    def chunk_size(self) -> int:
        return self.policy.chunk_size

    def obs_tensors(self, obs: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        """``obs["state"]`` (B, S) float; optional ``obs["images"]`` (B, n_cam, H, W, 3) uint8."""
        out = {"state": self.norm.state(torch.as_tensor(np.asarray(obs["state"]), dtype=torch.float32, device=self.device))}
        if "images" in obs and obs["images"] is not None:
            img = torch.as_tensor(np.asarray(obs["images"]), device=self.device)
            out["images"] = img.permute(0, 1, 4, 2, 3).float() / 255.0
        return out

    @torch.no_grad()
    def __call__(self, obs: dict[str, np.ndarray], prefix: np.ndarray | None = None, delay: int = 0,
                 **kwargs) -> np.ndarray:
        return self.predict(obs, prefix, delay, **kwargs)

    def predict(self, obs, prefix=None, delay=0, *, grad: bool = False, prefix_len: int | None = None,
                **kwargs) -> np.ndarray:
        """``prefix_len``: rows >= prefix_len of the prefix are zero in *normalized* units
        (A_p's "rest zeros", SPEC section 4), whatever the raw rows hold."""
        o = self.obs_tensors(obs)
        p = None
        if prefix is not None:
            p = self.norm.action(torch.as_tensor(np.asarray(prefix), dtype=torch.float32, device=self.device))
            if prefix_len is not None:
                p[:, max(int(prefix_len), 0):] = 0.0
        ctx = torch.enable_grad() if kwargs.get("method") == "rtc" else torch.no_grad()
        with ctx:
            a = self.policy.predict_chunk(o, p, delay, **kwargs)
        return self.norm.unaction(a.detach()).cpu().numpy()
