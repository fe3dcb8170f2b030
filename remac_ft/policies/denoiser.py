"""The network and plumbing shared by the flow and the diffusion policy.

``DenoiserBackbone`` is a DiT-style transformer: the P action tokens (linear in-projection
of the noisy chunk + a learned position embedding) and the observation tokens form one
sequence; every block is modulated by the embedded time through adaLN-Zero; a linear
head reads the action tokens out. Flow reads the output as a velocity, diffusion as the
noise.

Per-token time: each action token may carry its own time (``token_t``), so that rows the
model receives clean (a held prefix) can say so, as training-time RTC needs (SPEC section
9). A policy uses it when its config says ``prefix_time="clean"``; with the default
"chunk" nothing changes, and a checkpoint trained before per-token time loads as is.
The policies use the two-time form (``FixedTime``: every action row has the chunk's time
except the clean ones), whose fixed-time modulation is computed once per chunk, so a
prefix-held step costs what a chunk-time step costs; ``token_t`` is the general form.

``DenoiserPolicy`` holds what both policies do the same way: build the backbone, draw
noise reproducibly, put the clean prefix into the training input, check the sampling
arguments, and pick the LoRA targets.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from remac_ft.policies.base import ChunkPolicy, PolicyConfig, ShapeMeta, check_method, delay_mask
from remac_ft.policies.encoders import ObsEncoder
from remac_ft.policies.layers import AdaLNBlock, TimestepEmbedding, modulate, token_modulation
from remac_ft.policies.mixer import MixerBackbone


PREFIX_TIMES = ("chunk", "clean")


@dataclass
class DenoiserConfig(PolicyConfig):
    """Network size shared by flow and diffusion; CPU-sized defaults for state observations."""

    chunk_size: int = 16
    dim: int = 256
    num_heads: int = 4
    num_layers: int = 4
    ffn_mult: int = 4
    dropout: float = 0.0
    #: conditioning tokens produced from the state vector
    state_tokens: int = 2
    #: image encoder (only built when shape_meta.cameras is non-empty)
    image_channels: tuple[int, ...] = (32, 64, 128)
    image_grid: tuple[int, int] = (3, 4)
    #: default integration / sampling steps n
    num_steps: int = 10
    #: REMAC's optional mask embedding (paper appendix): a learned vector per token, for
    #: "held prefix" vs "to generate", added to the action tokens. Zero-initialised, so a
    #: policy that gains it computes exactly what it did before.
    mask_embedding: bool = False
    #: the time the held prefix rows carry: "chunk" (every action token has the chunk's
    #: time, as pretrained) or "clean" (per-token time: rows the model receives clean, the
    #: prefix held in sampling or put clean into the training input, carry the clean time,
    #: flow tau = 1 / diffusion k = 0; training-time RTC and REMAC's remac.prefix_time).
    prefix_time: str = "chunk"
    #: the network: "transformer" (DenoiserBackbone, the default) or "mixer" (the MLP-Mixer of
    #: RTC's and the REMAC authors' Kinetix code, remac_ft/policies/mixer.py; state only)
    backbone: str = "transformer"
    mixer_channel_hidden: int = 512  # mixer: the channel MLP's hidden width (released: 512)
    mixer_token_hidden: int = 64  # mixer: the token MLP's hidden width (released: 64)


@dataclass(frozen=True)
class FixedTime:
    """Per-token time in its two-time form: the action rows ``rows`` have the fixed time
    ``time``, every other token its sequence's time ``t``; the same function as
    ``token_t = torch.where(rows, time, t[:, None])``, with the fixed time's embedding and
    every adaLN layer's modulation for it precomputed.

    ``step_time`` set (a sampler's step, ``DenoiserBackbone.fixed_time_steps``): the other
    tokens' time is that one value for every sequence, and its modulation is precomputed
    too (``step_mods``), so the forward embeds no time at all; it must be the ``t`` the
    step passes. Made from the current weights: valid for the observation-token count it
    was made for, and only while the weights do not change (a sampler makes its steps' once
    per ``predict_chunk`` call, training one per step)."""

    time: float
    rows: torch.Tensor  # (B or 1, P) bool: the action rows at ``time``
    mask: torch.Tensor  # (B or 1, N + P, 1) bool: the same over the whole sequence (observations: False)
    block_mods: tuple[torch.Tensor, ...]  # per block, adaLN_modulation(silu(c_time)), (1, 6 dim)
    final_mod: torch.Tensor  # final_adaLN_modulation(silu(c_time)), (1, 2 dim)
    step_time: float | None = None
    step_mods: tuple[torch.Tensor, ...] | None = None  # per block, (1, 6 dim) at step_time
    step_final_mod: torch.Tensor | None = None  # (1, 2 dim) at step_time

    def token_times(self, t: torch.Tensor) -> torch.Tensor:
        """The (B, P) per-token times this stands for (the general form's ``token_t``)."""
        if self.step_time is not None:
            t = torch.full_like(t, self.step_time)
        return torch.where(self.rows, torch.tensor(self.time, dtype=t.dtype, device=t.device), t[:, None])


class DenoiserBackbone(nn.Module):
    def __init__(self, cfg: DenoiserConfig, shape_meta: ShapeMeta):
        super().__init__()
        dim, p = cfg.dim, cfg.chunk_size
        self.obs_encoder = ObsEncoder(shape_meta, dim, cfg.state_tokens, cfg.image_channels, cfg.image_grid)
        self.in_proj = nn.Linear(shape_meta.action_dim, dim)
        self.pos_embed = nn.Parameter(torch.randn(1, p, dim) * 0.02)
        self.time_embed = TimestepEmbedding(dim)
        self.blocks = nn.ModuleList(AdaLNBlock(dim, cfg.num_heads, cfg.ffn_mult, cfg.dropout)
                                    for _ in range(cfg.num_layers))
        self.final_norm = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.final_adaLN_modulation = nn.Linear(dim, 2 * dim)
        nn.init.zeros_(self.final_adaLN_modulation.weight)
        nn.init.zeros_(self.final_adaLN_modulation.bias)
        self.head = nn.Linear(dim, shape_meta.action_dim)
        self.mask_embed = zero_embedding(dim) if cfg.mask_embedding else None

    def fixed_time(self, time: float, rows: torch.Tensor, num_obs_tokens: int) -> FixedTime:
        """The two-time form for action rows ``rows`` (B or 1, P) bool at ``time``: that
        time's embedding and every adaLN layer's modulation for it, computed once."""
        return self.fixed_time_steps(time, rows, num_obs_tokens, None)

    def fixed_time_steps(self, time: float, rows: torch.Tensor, num_obs_tokens: int,
                         step_times: list[float] | None) -> FixedTime | list[FixedTime]:
        """``fixed_time`` for each of a sampler's step times at once (one time embedding and
        one matmul per adaLN layer for all of them and ``time``): a list, one per step;
        ``step_times=None``: one ``FixedTime`` whose other tokens' time comes with each call."""
        times = [float(time)] + ([] if step_times is None else [float(v) for v in step_times])
        c = F.silu(self.time_embed(torch.tensor(times, device=rows.device)))
        mods = [blk.adaLN_modulation(c) for blk in self.blocks]
        final = self.final_adaLN_modulation(c)
        mask = F.pad(rows, (num_obs_tokens, 0), value=False)[..., None]
        head = tuple(m[:1] for m in mods), final[:1]
        if step_times is None:
            return FixedTime(times[0], rows, mask, *head)
        return [FixedTime(times[0], rows, mask, *head, times[i], tuple(m[i:i + 1] for m in mods), final[i:i + 1])
                for i in range(1, len(times))]

    def forward(self, x: torch.Tensor, obs_tokens: torch.Tensor, t: torch.Tensor,
                token_mask: torch.Tensor | None = None, token_t: torch.Tensor | None = None,
                fixed: FixedTime | None = None) -> torch.Tensor:
        """x (B, P, D) noisy chunk, obs_tokens (B, N, dim), t (B,) time in [0, 1] -> (B, P, D).

        ``token_mask`` (B, P): 1 for rows to generate, 0 for held prefix rows (only read when
        the mask embedding exists; None = generate every row). ``token_t`` (B, P): a time per
        action token (per-token time conditioning: the time embedding and every adaLN
        modulation are then per token; the observation tokens keep the chunk's time ``t``).
        None = every token has ``t``, exactly today's computation; ``token_t`` equal to ``t``
        in every row computes the same function. ``fixed`` (from ``fixed_time`` or
        ``fixed_time_steps``): per-token time in the two-time form, the same function as
        its ``token_times(t)`` as ``token_t`` at the cost of one ``torch.where`` per adaLN
        layer; with a step's precomputed modulation (``fixed.step_mods``) ``t`` is not read
        (it must be ``fixed.step_time``) and no time is embedded."""
        p = x.shape[1]
        a = self.in_proj(x) + self.pos_embed[:, :p]
        if self.mask_embed is not None:
            m = torch.ones(x.shape[:2], device=x.device) if token_mask is None else token_mask
            a = a + self.mask_embed(m.long())
        h = torch.cat([obs_tokens, a], dim=1)
        if fixed is not None:
            if token_t is not None:
                raise ValueError("pass token_t (any per-token times) or fixed (the two-time form), not both")
            if fixed.mask.shape[1] != h.shape[1]:
                raise ValueError(f"fixed was made for {fixed.mask.shape[1]} tokens, the sequence has {h.shape[1]}")
            steps = fixed.step_mods
            c = self.time_embed(t) if steps is None else None
            for i, blk in enumerate(self.blocks):
                h = blk(h, c, fixed=(fixed.mask, fixed.block_mods[i], None if steps is None else steps[i]))
            shift, scale = token_modulation(self.final_adaLN_modulation, c, fixed=(
                fixed.rows[..., None], fixed.final_mod, fixed.step_final_mod)).chunk(2, dim=-1)
            return self.head(modulate(self.final_norm(h[:, -p:]), shift, scale))
        if token_t is None:
            c, index, head_index = self.time_embed(t), None, None
        else:
            if token_t.shape != x.shape[:2]:
                raise ValueError(f"token_t must be (B, P) = {tuple(x.shape[:2])}, got {tuple(token_t.shape)}")
            times = torch.cat([t.to(token_t.dtype)[:, None].expand(-1, obs_tokens.shape[1]), token_t], dim=1)
            # embed each distinct time once (a step of sampling has two: tau and "clean")
            values, index = torch.unique(times, return_inverse=True)
            c, head_index = self.time_embed(values), index[:, -p:]
        for blk in self.blocks:
            h = blk(h, c, index)
        shift, scale = token_modulation(self.final_adaLN_modulation, c, head_index).chunk(2, dim=-1)
        return self.head(modulate(self.final_norm(h[:, -p:]), shift, scale))


BACKBONES = {"transformer": DenoiserBackbone, "mixer": MixerBackbone}


def zero_embedding(dim: int) -> nn.Embedding:
    emb = nn.Embedding(2, dim)
    nn.init.zeros_(emb.weight)
    return emb


def randn(shape, generator: torch.Generator | None, device, dtype=torch.float32) -> torch.Tensor:
    """Gaussian noise drawn on the generator's device (so a CPU generator works anywhere)."""
    gdev = generator.device if generator is not None else device
    return torch.randn(shape, generator=generator, device=gdev, dtype=dtype).to(device)


class DenoiserPolicy(ChunkPolicy):
    """Common base of ``FlowPolicy`` and ``DiffusionPolicy`` (not registered itself)."""

    supported_methods = ("none", "hold", "rtc")
    stochastic = True
    #: the network time of a clean row (flow: tau = 1; diffusion: k / T = 0)
    clean_time: float = 1.0

    def __init__(self, config: DenoiserConfig, shape_meta: ShapeMeta):
        super().__init__(config, shape_meta)
        if config.prefix_time not in PREFIX_TIMES:
            raise ValueError(f"policy.prefix_time must be one of {', '.join(PREFIX_TIMES)}, got {config.prefix_time!r}")
        if config.backbone not in BACKBONES:
            raise ValueError(f"policy.backbone must be one of {', '.join(BACKBONES)}, got {config.backbone!r}")
        self.net = BACKBONES[config.backbone](config, shape_meta)

    @property
    def device(self) -> torch.device:
        return self.net.head.weight.device

    def enable_mask_embedding(self) -> None:
        """Add the (zero-initialised) mask embedding, e.g. to a base trained without it."""
        if self.net.mask_embed is None:
            self.net.mask_embed = zero_embedding(self.config.dim).to(self.device)
        self.config.mask_embedding = True

    def enable_prefix_time(self) -> None:
        """Per-token time from now on: held / clean prefix rows carry the clean time."""
        self.config.prefix_time = "clean"

    def _clean_time(self, clean_rows: torch.Tensor | None, obs_tokens: torch.Tensor,
                    step_times: list[float] | None = None) -> FixedTime | list[FixedTime] | None:
        """Per-token time for the rows ``clean_rows`` (B, P) that are clean (``clean_time``
        there, the chunk's time elsewhere) in the two-time form: one ``FixedTime`` (training)
        or, with a sampler's ``step_times``, one per step, all made at once; None (one time
        per chunk) when the policy keeps the chunk's time or no row is clean."""
        if self.config.prefix_time != "clean" or clean_rows is None or not bool(clean_rows.any()):
            return None
        return self.net.fixed_time_steps(self.clean_time, clean_rows, obs_tokens.shape[1], step_times)

    def _training_clean_rows(self, delay, prefix_input: str, x: torch.Tensor) -> torch.Tensor | None:
        """The rows of a training input that are the clean chunk (rows < d with prefix_input=clean)."""
        if delay is None or prefix_input != "clean":
            return None
        return delay_mask(delay.to(x.device), x.shape[1]) == 0

    @staticmethod
    def _token_mask(delay, chunk_size: int, ref: torch.Tensor) -> torch.Tensor | None:
        return None if delay is None else delay_mask(delay.to(ref.device), chunk_size)

    def _check_actions(self, actions: torch.Tensor) -> None:
        if actions.shape[1:] != (self.chunk_size, self.action_dim):
            raise ValueError(f"actions must be (B, {self.chunk_size}, {self.action_dim}), got {tuple(actions.shape)}")

    @staticmethod
    def _prefix_input(x: torch.Tensor, clean: torch.Tensor, delay: torch.Tensor | None, prefix_input: str) -> torch.Tensor:
        """Replace the first d positions of the model input by the clean chunk (prefix_input="clean")."""
        if prefix_input not in ("clean", "noisy"):
            raise ValueError(f"prefix_input must be 'clean' or 'noisy', got {prefix_input!r}")
        if delay is None or prefix_input == "noisy":
            return x
        m = delay_mask(delay.to(x.device), x.shape[1])[..., None].bool()
        return torch.where(m, x, clean)

    def _sampling_args(self, obs, prefix, delay, method, num_steps, init):
        """Validate predict_chunk's arguments; returns (batch, n, use_prefix, hold mask or None)."""
        check_method(self, method)
        if init not in ("prefix", "noise"):
            raise ValueError(f"init must be 'prefix' or 'noise', got {init!r}")
        b = obs["state"].shape[0]
        n = int(num_steps or self.config.num_steps)
        if n < 1:
            raise ValueError(f"num_steps must be >= 1, got {n}")
        use_prefix = prefix is not None and method != "none"
        if use_prefix and prefix.shape != (b, self.chunk_size, self.action_dim):
            raise ValueError(f"prefix must be (B, P, D) = {(b, self.chunk_size, self.action_dim)}, got {tuple(prefix.shape)}")
        mask = None
        if use_prefix and method == "hold":
            d = delay.to(self.device) if torch.is_tensor(delay) else delay
            mask = delay_mask(d, self.chunk_size, b, device=self.device)[..., None].bool()
        return b, n, use_prefix, mask

    @staticmethod
    def _rtc_weights(rtc_weights, ref: torch.Tensor) -> torch.Tensor:
        if rtc_weights is None:
            raise ValueError("method 'rtc' needs rtc_weights (P,)")
        w = torch.as_tensor(rtc_weights, dtype=ref.dtype, device=ref.device)
        if w.shape != (ref.shape[1],):
            raise ValueError(f"rtc_weights must have shape ({ref.shape[1]},), got {tuple(w.shape)}")
        return w[None, :, None]

    @staticmethod
    def _rtc_guidance_weight(tau: float, beta: float) -> float:
        """min(beta, (1 - tau) / (tau r^2)), r^2 = (1 - tau)^2 / (tau^2 + (1 - tau)^2) (RTC)."""
        if tau <= 0.0:
            return beta
        if tau >= 1.0:
            return 0.0
        r2 = (1 - tau) ** 2 / (tau ** 2 + (1 - tau) ** 2)
        return min(beta, (1 - tau) / (tau * r2))

    def gate_layout(self) -> dict[str, str]:
        """The action-row layers: the in-projection and the head see the P rows, every block
        the [observation tokens; action rows] sequence; the observation encoder is not per row."""
        names = [n.removesuffix(".base_layer") for n, m in self.named_modules()  # peft wraps the layer
                 if isinstance(m, nn.Linear) and "time_embed" not in n and "adaLN_modulation" not in n]
        if isinstance(self.net, MixerBackbone):
            return MixerBackbone.gate_layout(names)
        out = {}
        for name in names:
            if name in ("net.in_proj", "net.head"):
                out[name] = "rows"
            elif name.startswith("net.blocks."):
                out[name] = "tail"
        return out

    def default_lora_targets(self) -> list[str]:
        """Every nn.Linear except the time-embedding MLP and the adaLN modulations (paper, Kinetix)."""
        return [name for name, mod in self.named_modules()
                if isinstance(mod, nn.Linear) and "time_embed" not in name and "adaLN_modulation" not in name]
