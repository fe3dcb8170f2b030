"""Observation encoders: normalized observations -> conditioning tokens of width ``dim``.

* ``StateEncoder``: an MLP over the state vector (joint positions/velocities, object
  pose) producing a few tokens; the CPU default.
* ``ImageEncoder``: a small conv net with GroupNorm (batch-size independent, unlike
  BatchNorm, so single-observation inference matches training), shared across cameras,
  pooled to a fixed grid so the token count does not depend on the image size; each
  token gets a learned spatial and camera embedding.
* ``ObsEncoder``: both together, the one entry point the policies call.
"""

from __future__ import annotations

import torch
from torch import nn

from remac_ft.policies.base import ShapeMeta
from remac_ft.policies.layers import MLP


class StateEncoder(nn.Module):
    def __init__(self, state_dim: int, dim: int, num_tokens: int = 2):
        super().__init__()
        self.num_tokens = num_tokens
        self.dim = dim
        self.mlp = MLP(state_dim, 2 * dim, out_dim=num_tokens * dim)
        self.token_embed = nn.Parameter(torch.randn(num_tokens, dim) * 0.02)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        """(B, S) -> (B, num_tokens, dim)."""
        return self.mlp(state).view(state.shape[0], self.num_tokens, self.dim) + self.token_embed


class ImageEncoder(nn.Module):
    def __init__(self, num_cameras: int, dim: int, channels: tuple[int, ...] = (32, 64, 128),
                 grid: tuple[int, int] = (3, 4)):
        super().__init__()
        layers, c_in = [], 3
        for c in channels:
            layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), nn.GroupNorm(min(8, c), c), nn.SiLU()]
            c_in = c
        self.convs = nn.Sequential(*layers)
        self.pool = nn.AdaptiveAvgPool2d(tuple(grid))
        self.proj = nn.Linear(c_in, dim)
        self.spatial_embed = nn.Parameter(torch.randn(grid[0] * grid[1], dim) * 0.02)
        self.camera_embed = nn.Parameter(torch.randn(num_cameras, dim) * 0.02)
        self.num_cameras = num_cameras

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(B, n_cam, 3, H, W) in [0, 1] -> (B, n_cam * grid_h * grid_w, dim)."""
        b, n = images.shape[:2]
        if n != self.num_cameras:
            raise ValueError(f"expected {self.num_cameras} cameras, got images of shape {tuple(images.shape)}")
        x = (images.flatten(0, 1) - 0.5) / 0.25
        feat = self.pool(self.convs(x)).flatten(2).transpose(1, 2)  # (B*n, g, C)
        tok = self.proj(feat).view(b, n, -1, self.proj.out_features)
        tok = tok + self.spatial_embed[None, None] + self.camera_embed[None, :, None]
        return tok.flatten(1, 2)


class ObsEncoder(nn.Module):
    """Obs dict -> tokens (B, N, dim): state tokens, then image tokens if cameras are set."""

    def __init__(self, shape_meta: ShapeMeta, dim: int, state_tokens: int = 2,
                 image_channels: tuple[int, ...] = (32, 64, 128), image_grid: tuple[int, int] = (3, 4)):
        super().__init__()
        self.state = StateEncoder(shape_meta.state_dim, dim, state_tokens)
        self.cameras = tuple(shape_meta.cameras)
        self.images = ImageEncoder(len(self.cameras), dim, tuple(image_channels), tuple(image_grid)) if self.cameras else None

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        tokens = [self.state(obs["state"])]
        if self.images is not None:
            if obs.get("images") is None:
                raise ValueError(f"this policy was built for cameras {list(self.cameras)}; obs lacks 'images'")
            tokens.append(self.images(obs["images"]))
        return torch.cat(tokens, dim=1)
