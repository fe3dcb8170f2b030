"""Configuration of the flow-matching policy."""

from __future__ import annotations

from dataclasses import dataclass

from remac_ft.policies.denoiser import DenoiserConfig


@dataclass
class FlowConfig(DenoiserConfig):
    """Rectified flow (RTC/pi0 convention, tau = 0 noise, 1 data); all fields in DenoiserConfig:
    chunk_size 16, dim 256, num_heads 4, num_layers 4, ffn_mult 4, dropout 0.0,
    state_tokens 2, image_channels (32, 64, 128), image_grid (3, 4), num_steps 10."""
