"""Configuration of the diffusion policy."""

from __future__ import annotations

from dataclasses import dataclass

from remac_ft.policies.denoiser import DenoiserConfig


@dataclass
class DiffusionConfig(DenoiserConfig):
    """DDPM (epsilon prediction, squared-cosine betas) trained, DDIM (eta = 0) sampled.

    Network fields as in DenoiserConfig; ``num_steps`` (default 10) is the number of DDIM
    steps, at most ``num_train_timesteps``.
    """

    num_train_timesteps: int = 100
