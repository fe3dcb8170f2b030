"""The policy contract every chunking policy implements (SPEC section 2).

A policy is a plain ``nn.Module`` that works in *normalized* units (observations and
actions standardized with the dataset statistics; ``remac_ft.policies.normalize`` does
the conversion at the edges). Its roles:

* ``training_terms``: the per-timestep, per-sample residual terms of its training loss,
  so that REMAC can weight them with a prefix mask and compare them with the frozen base.
  The randomness it draws (noise, flow time, latent sample) comes back in ``noise`` and
  can be passed in again, so the adapted and the frozen model see the *same* input x.
* ``predict_chunk``: a full chunk (B, P, D), optionally with a known prefix of previous
  actions held fixed (SPEC section 4) or softly guided (RTC).
* ``default_lora_targets``: which modules LoRA adapts by default (a peft regex).
* ``config``: a dataclass that rebuilds the policy with no recipe (``to_dict``/``from_dict``).

Observations are a dict of tensors: ``"state"`` (B, S) float, and for pixel policies
``"images"`` (B, n_cameras, 3, H, W) float in [0, 1].
"""

from __future__ import annotations

import dataclasses
import difflib
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import torch
from torch import nn


@dataclass
class ShapeMeta:
    """What the policy consumes and produces; shared by the dataset and the policy."""

    state_dim: int
    action_dim: int = 14
    cameras: tuple[str, ...] = ()
    image_size: tuple[int, int] = (120, 160)

    def to_dict(self) -> dict:
        return {"state_dim": self.state_dim, "action_dim": self.action_dim,
                "cameras": list(self.cameras), "image_size": list(self.image_size)}

    @classmethod
    def from_dict(cls, d: dict) -> "ShapeMeta":
        return cls(int(d["state_dim"]), int(d["action_dim"]), tuple(d.get("cameras", ())),
                   tuple(d.get("image_size", (120, 160))))


@dataclass
class PolicyConfig:
    """Base of the per-policy configs. Subclasses add their own fields."""

    chunk_size: int = 8

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict | None) -> "PolicyConfig":
        d = dict(d or {})
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = [k for k in d if k not in names]
        if unknown:
            k = unknown[0]
            near = difflib.get_close_matches(k, sorted(names), n=3)
            hint = f"; did you mean {', '.join(near)}?" if near else ""
            raise ValueError(
                f"unknown key policy.{k} for {cls.__name__}{hint} (valid keys: {', '.join(sorted(names))})"
            )
        kwargs = {}
        for f in dataclasses.fields(cls):
            if f.name in d:
                v = d[f.name]
                if isinstance(f.default, tuple) or f.type in ("tuple[int, ...]", "tuple[str, ...]"):
                    v = tuple(v)
                kwargs[f.name] = v
        return cls(**kwargs)


class TrainTerms(NamedTuple):
    """One training forward pass, before any reduction.

    pred, target: (B, P, D): flow -> velocity and A - eps; diffusion -> predicted and true
    noise; ACT -> predicted and true actions. ``norm`` says how a residual is measured
    ("l2": squared l2 summed over D, "l1": l1 summed over D). ``extra``: (B,) per-sample
    loss that no mask applies to (ACT: beta * KL), or None. ``noise``: the randomness
    drawn, to rebuild the identical input for the frozen base.
    """

    pred: torch.Tensor
    target: torch.Tensor
    norm: str
    extra: torch.Tensor | None = None
    noise: dict = {}
    logs: dict = {}


def residual(pred: torch.Tensor, target: torch.Tensor, norm: str) -> torch.Tensor:
    """Per-timestep residual (B, P): squared l2 or l1 summed over the action dimension."""
    diff = pred - target
    if norm == "l2":
        return diff.pow(2).sum(-1)
    if norm == "l1":
        return diff.abs().sum(-1)
    raise ValueError(f"unknown norm {norm!r}")


def delay_mask(delay: torch.Tensor | int, chunk_size: int, batch: int | None = None,
               device: torch.device | None = None) -> torch.Tensor:
    """m_d[i] = 1[i >= d] (eq. 2), shape (B, P), float. ``delay`` is an int or (B,) tensor."""
    if not torch.is_tensor(delay):
        delay = torch.full((batch or 1,), int(delay), dtype=torch.long, device=device)
    idx = torch.arange(chunk_size, device=delay.device)
    return (idx[None, :] >= delay[:, None]).float()


class ChunkPolicy(nn.Module):
    """Base class of the chunking policies; a user's own policy subclasses it too."""

    policy_type: ClassVar[str] = ""
    config_class: ClassVar[type[PolicyConfig]] = PolicyConfig
    #: which execution methods ``predict_chunk`` supports ("hold" is required)
    supported_methods: ClassVar[tuple[str, ...]] = ("none", "hold")
    #: whether sampling is stochastic (BID needs it)
    stochastic: ClassVar[bool] = True

    def __init__(self, config: PolicyConfig, shape_meta: ShapeMeta):
        super().__init__()
        self.config = config
        self.shape_meta = shape_meta

    @property
    def chunk_size(self) -> int:
        return int(self.config.chunk_size)

    @property
    def action_dim(self) -> int:
        return int(self.shape_meta.action_dim)

    def training_terms(
        self,
        obs: dict[str, torch.Tensor],
        actions: torch.Tensor,
        *,
        clean: torch.Tensor | None = None,
        delay: torch.Tensor | None = None,
        prefix_input: str = "clean",
        noise: dict | None = None,
    ) -> TrainTerms:
        """Loss terms for ground-truth ``actions`` (B, P, D).

        ``clean`` (default ``actions``) is the clean end of the interpolation (REMAC's
        A_mix); the regression target stays built from ``actions``. ``delay`` (B,) with
        ``prefix_input="clean"`` puts the clean first d positions of ``clean`` into the
        model input instead of noising them. ``noise`` replays the randomness of an
        earlier call (same x, same tau).
        """
        raise NotImplementedError

    def predict_chunk(
        self,
        obs: dict[str, torch.Tensor],
        prefix: torch.Tensor | None = None,
        delay: int | torch.Tensor = 0,
        *,
        method: str = "hold",
        num_steps: int | None = None,
        init: str = "prefix",
        rtc_weights: torch.Tensor | None = None,
        rtc_beta: float = 5.0,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """A chunk (B, P, D) in normalized units.

        ``prefix`` (B, P, D): its first P - h rows are the previous chunk's unexecuted
        actions (rest zeros). ``method``: "none" ignores the prefix (naive async);
        "hold" keeps positions < delay at the prefix through sampling (eq. 7; ACT
        overwrites them); "rtc" guides toward the prefix with ``rtc_weights`` (P,)
        (flow and diffusion only). ``prefix=None`` samples from noise (eq. 1).
        ``init``: "prefix" starts integration at A_p (paper default) or "noise".
        """
        raise NotImplementedError

    def default_lora_targets(self) -> str | list[str]:
        """peft ``target_modules``: a regex over module names or a list of name suffixes."""
        raise NotImplementedError

    def gate_layout(self) -> dict[str, str]:
        """Which modules work per action row, for the delay-gated adapter (``remac.adapter_gate=mask``):
        module name -> "rows" (input (B, P, F), one token per row) or "tail" (input (B, N + P, F),
        the P action rows last). Layers not named keep a plain, ungated adapter. The default refuses."""
        raise NotImplementedError(
            f"remac.adapter_gate=mask needs {self.policy_type or type(self).__name__}.gate_layout(): the "
            f"modules whose tokens are the chunk's action rows (see remac_ft/remac/gate.py)"
        )

    def reset(self) -> None:
        """Clear per-episode state (none by default)."""

    def enable_mask_embedding(self) -> None:
        """Add REMAC's optional mask embedding (paper appendix) to this policy, zero-initialised.

        Policies whose network takes the noisy chunk as tokens (flow, diffusion) implement it;
        the default refuses with a clear message."""
        raise NotImplementedError(
            f"remac.mask_embedding is not supported by the {self.policy_type or type(self).__name__} policy "
            f"(it needs action tokens in the network input: flow and diffusion have them)"
        )

    def enable_prefix_time(self) -> None:
        """Per-token time conditioning: rows given clean (the held prefix) carry the clean time.

        Training-time RTC and ``remac.prefix_time=clean`` need it; policies with a denoising
        time per action token (flow, diffusion) implement it; the default refuses."""
        raise NotImplementedError(
            f"per-token time (remac.method=ttrtc, remac.prefix_time=clean) is not supported by the "
            f"{self.policy_type or type(self).__name__} policy: it needs a denoising time per action "
            f"token (flow and diffusion have one; ACT has no time)"
        )

    def enable_prefix_conditioning(self) -> None:
        """Add a zero-initialised input that feeds the held prefix (rows < d) to the network.

        For policies with no action input (ACT); flow and diffusion already see the prefix
        in their noisy chunk (``prefix_input``). The default refuses with a clear message."""
        raise NotImplementedError(
            f"remac.prefix_conditioning is not supported by the {self.policy_type or type(self).__name__} "
            f"policy (ACT implements it; flow and diffusion already take the prefix as their input: "
            f"use remac.prefix_input=clean)"
        )


def check_method(policy: ChunkPolicy, method: str) -> None:
    if method not in policy.supported_methods:
        raise NotImplementedError(
            f"method {method!r} is not applicable to the {policy.policy_type or type(policy).__name__} "
            f"policy (supported: {', '.join(policy.supported_methods)})"
        )
