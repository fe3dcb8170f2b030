"""ACT (Zhao et al. 2023): a CVAE whose decoder predicts the whole chunk in one pass.

* ``vae_encoder`` (training only): transformer over [CLS, state, the P actions of the
  ``clean`` chunk] -> (mu, logvar) of z. REMAC feeds A_mix here.
* ``decoder``: transformer encoder over [z token, obs tokens], then a transformer decoder
  whose P learned queries cross-attend to that memory. Everything the conditional
  p(A | z, o) needs lives under ``decoder`` (except the obs encoder, ACT's "backbone"),
  so the default LoRA targets are simply "decoder.* + action_head" (paper appendix).
* ``action_head``: linear read-out to actions.

* ``prefix_in`` (only with ``config.prefix_conditioning``, see ``act/prefix.py``): the
  held prefix rows < d, projected and added to the decoder queries; zero-initialised.

Loss: l1(actions) + kl_weight * KL; at inference z = 0, so sampling is deterministic.
Without ``prefix_in`` the decoder has no action input, so ``delay``/``prefix_input`` change
nothing in training; with it, rows < d of ``clean`` (REMAC's A_mix) are its input.
"hold" overwrites the first d predicted actions with the prefix either way.
"""

from __future__ import annotations

import re

import torch
from torch import nn

from remac_ft.policies.act.config import ACTConfig
from remac_ft.policies.act.prefix import PrefixInput
from remac_ft.policies.base import ChunkPolicy, ShapeMeta, TrainTerms, check_method, delay_mask
from remac_ft.policies.encoders import ObsEncoder
from remac_ft.policies.layers import TransformerBlock


class CVAEEncoder(nn.Module):
    def __init__(self, cfg: ACTConfig, shape_meta: ShapeMeta):
        super().__init__()
        dim = cfg.dim
        self.cls = nn.Parameter(torch.randn(1, 1, dim) * 0.02)
        self.state_proj = nn.Linear(shape_meta.state_dim, dim)
        self.action_proj = nn.Linear(shape_meta.action_dim, dim)
        self.pos_embed = nn.Parameter(torch.randn(1, cfg.chunk_size + 2, dim) * 0.02)
        self.blocks = nn.ModuleList(TransformerBlock(dim, cfg.num_heads, cfg.ffn_mult, cfg.dropout)
                                    for _ in range(cfg.vae_layers))
        self.norm = nn.LayerNorm(dim)
        self.latent_proj = nn.Linear(dim, 2 * cfg.latent_dim)

    def forward(self, state: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        b = state.shape[0]
        h = torch.cat([self.cls.expand(b, -1, -1), self.state_proj(state)[:, None], self.action_proj(actions)], 1)
        h = h + self.pos_embed
        for blk in self.blocks:
            h = blk(h)
        mu, logvar = self.latent_proj(self.norm(h[:, 0])).chunk(2, dim=-1)
        return mu, logvar


class ACTDecoder(nn.Module):
    def __init__(self, cfg: ACTConfig):
        super().__init__()
        dim = cfg.dim
        self.latent_in = nn.Linear(cfg.latent_dim, dim)
        self.latent_embed = nn.Parameter(torch.randn(1, 1, dim) * 0.02)
        self.enc_blocks = nn.ModuleList(TransformerBlock(dim, cfg.num_heads, cfg.ffn_mult, cfg.dropout)
                                        for _ in range(cfg.encoder_layers))
        self.enc_norm = nn.LayerNorm(dim)
        self.queries = nn.Parameter(torch.randn(1, cfg.chunk_size, dim) * 0.02)
        self.dec_blocks = nn.ModuleList(TransformerBlock(dim, cfg.num_heads, cfg.ffn_mult, cfg.dropout, cross=True)
                                        for _ in range(cfg.decoder_layers))
        self.dec_norm = nn.LayerNorm(dim)

    def forward(self, z: torch.Tensor, obs_tokens: torch.Tensor, query_input: torch.Tensor | None = None) -> torch.Tensor:
        """z (B, latent), obs_tokens (B, N, dim) -> (B, P, dim); ``query_input`` (B, P, dim)
        is added to the queries (the prefix input)."""
        mem = torch.cat([(self.latent_in(z) + self.latent_embed[:, 0])[:, None], obs_tokens], 1)
        for blk in self.enc_blocks:
            mem = blk(mem)
        mem = self.enc_norm(mem)
        h = self.queries.expand(z.shape[0], -1, -1)
        if query_input is not None:
            h = h + query_input
        for blk in self.dec_blocks:
            h = blk(h, mem)
        return self.dec_norm(h)


class ACTPolicy(ChunkPolicy):
    policy_type = "act"
    config_class = ACTConfig
    supported_methods = ("none", "hold")
    stochastic = False

    def __init__(self, config: ACTConfig, shape_meta: ShapeMeta):
        super().__init__(config, shape_meta)
        self.obs_encoder = ObsEncoder(shape_meta, config.dim, config.state_tokens, config.image_channels,
                                      config.image_grid)
        self.vae_encoder = CVAEEncoder(config, shape_meta)
        self.decoder = ACTDecoder(config)
        self.action_head = nn.Linear(config.dim, shape_meta.action_dim)
        self.prefix_in = PrefixInput(shape_meta.action_dim, config.dim) if config.prefix_conditioning else None

    def enable_prefix_conditioning(self) -> None:
        """Add the (zero-initialised) prefix input, e.g. to a base trained without it."""
        if self.prefix_in is None:
            self.prefix_in = PrefixInput(self.action_dim, self.config.dim).to(self.action_head.weight.device)
        self.config.prefix_conditioning = True

    def _decode(self, obs, z: torch.Tensor, prefix: torch.Tensor | None = None, delay=None) -> torch.Tensor:
        q = None if self.prefix_in is None else self.prefix_in(prefix, delay, z.shape[0], self.chunk_size)
        return self.action_head(self.decoder(z, self.obs_encoder(obs), q))

    def training_terms(self, obs, actions, *, clean=None, delay=None, prefix_input="clean", noise=None) -> TrainTerms:
        """pred = decoded actions, target = actions, extra = kl_weight * KL (B,); noise = {"z_eps"}."""
        if actions.shape[1:] != (self.chunk_size, self.action_dim):
            raise ValueError(f"actions must be (B, {self.chunk_size}, {self.action_dim}), got {tuple(actions.shape)}")
        if prefix_input not in ("clean", "noisy"):
            raise ValueError(f"prefix_input must be 'clean' or 'noisy', got {prefix_input!r}")
        clean = actions if clean is None else clean
        mu, logvar = self.vae_encoder(obs["state"], clean)
        if noise is None:
            noise = {"z_eps": torch.randn_like(mu)}
        z = mu + (0.5 * logvar).exp() * noise["z_eps"]
        # the prefix input sees rows < d of the clean chunk; "noisy" (no noise in ACT) withholds it
        held = clean if prefix_input == "clean" else None
        pred = self._decode(obs, z, held, delay)
        kl = -0.5 * (1 + logvar - mu.pow(2) - logvar.exp()).sum(-1)
        return TrainTerms(pred, actions, "l1", self.config.kl_weight * kl, {"z_eps": noise["z_eps"]},
                          {"kl": kl.detach()})

    def predict_chunk(self, obs, prefix=None, delay=0, *, method="hold", num_steps=None, init="prefix",
                      rtc_weights=None, rtc_beta=5.0, generator=None) -> torch.Tensor:
        """One decoder pass with z = 0; "hold" feeds rows < delay of the prefix to the prefix
        input (when the policy has one) and overwrites those rows with the prefix.
        ``num_steps``, ``init``, ``generator`` do not apply to ACT and are ignored."""
        check_method(self, method)
        b = obs["state"].shape[0]
        dev = self.action_head.weight.device
        z = torch.zeros(b, self.config.latent_dim, device=dev)
        hold = prefix is not None and method == "hold"
        if hold and prefix.shape != (b, self.chunk_size, self.action_dim):
            raise ValueError(f"prefix must be (B, P, D) = {(b, self.chunk_size, self.action_dim)}, "
                             f"got {tuple(prefix.shape)}")
        d = (delay.to(dev) if torch.is_tensor(delay) else delay) if hold else 0
        a = self._decode(obs, z, prefix if hold else None, d)
        if hold:
            a = torch.where(delay_mask(d, self.chunk_size, b, device=a.device)[..., None].bool(), a, prefix)
        return a

    def gate_layout(self) -> dict[str, str]:
        """The decoder's query stream (P rows) and the action head are per row; the decoder's
        encoder and the cross-attention's keys and values (the memory) are not."""
        out = {}
        for name, mod in self.named_modules():
            name = name.removesuffix(".base_layer")  # the same layer once peft wrapped it
            if not isinstance(mod, nn.Linear):
                continue
            if name == "action_head" or (name.startswith("decoder.dec_blocks.")
                                         and not re.search(r"cross_attn\.(k|v)_proj$", name)):
                out[name] = "rows"
        return out

    def default_lora_targets(self) -> list[str]:
        """The decoder's linear layers and the action head (paper appendix); the prefix input,
        when present, is trained whole (``modules_to_save``), not through LoRA."""
        return [name for name, mod in self.named_modules()
                if isinstance(mod, nn.Linear) and (name.startswith("decoder.") or name == "action_head")]
