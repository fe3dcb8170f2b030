"""Configuration of the ACT policy (Zhao et al. 2023)."""

from __future__ import annotations

from dataclasses import dataclass

from remac_ft.policies.base import PolicyConfig


@dataclass
class ACTConfig(PolicyConfig):
    """CPU-sized ACT.

    ``kl_weight`` (beta) multiplies the per-sample KL, which is added to the l1 residual
    *summed* over the action dimension and averaged over timesteps (SPEC section 3).
    ACT's own code averages the l1 over the action dimension too, so its beta = 10 weighs
    the KL D times more relative to the l1; set ``kl_weight = 10 * action_dim`` to
    reproduce that balance exactly.
    ``decoder_layers`` = 1 follows ACT's effective behaviour (its code configures 7 but
    only the first decoder layer's output is used) and LeRobot's default.
    """

    chunk_size: int = 20
    dim: int = 256
    num_heads: int = 4
    ffn_mult: int = 4
    dropout: float = 0.1
    #: CVAE encoder (posterior q(z | state, actions)) layers
    vae_layers: int = 4
    #: decoder: transformer encoder over [z, obs tokens], transformer decoder with P queries
    encoder_layers: int = 4
    decoder_layers: int = 1
    latent_dim: int = 32
    kl_weight: float = 10.0
    state_tokens: int = 2
    image_channels: tuple[int, ...] = (32, 64, 128)
    image_grid: tuple[int, int] = (3, 4)
    #: the decoder's prefix input (``remac.prefix_conditioning``): rows < d of the decoder
    #: queries get a linear projection of the held prefix action plus a learned "held /
    #: to generate" embedding. Zero-initialised, so a base trained without it computes
    #: exactly what it did before; REMAC switches it on and trains it.
    prefix_conditioning: bool = False
