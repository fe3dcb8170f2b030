"""Training-time RTC (Black, Ren, Equi, Levine 2025; SPEC section 9) as a finetune method.

Per sample: d ~ U{q_min..q_max} (SPEC: U{0..d_max}; ``remac.q_min`` defaults to 0), the
first d rows of the model input are the clean ground truth and carry their own time (the
clean time: flow tau = 1, diffusion k = 0; per-token time conditioning), the other rows
are noised at the sampled time, and the loss covers rows >= d (and not padded) only. No
Delta term, no self-conditioned curriculum, no annealing. At inference the first d rows
are held at the executed prefix with the clean time, the rest integrate from noise (the
harness method ``ttrtc``: prefix held, ``sampling.init`` as configured).
``remac.state_input=committed`` adds VLASH's input: for d > 0 the state's joint position is
the last committed action (the prefix's row d - 1), in training and at inference.

It lives beside REMAC (``RemacModule`` runs it when ``remac.method=ttrtc``) because it
shares everything else: the LoRA wrapping, the frozen parameters, the export and merge.
The loss is weighted by ``remac.lambda_m`` like REMAC's L_m, so the optimizer (gradient
clipping included) sees the same scale as the +LoRA and REMAC rows it is compared with.
"""

from __future__ import annotations

import torch

from remac_ft.data.dataset import batch_obs
from remac_ft.policies.base import ChunkPolicy, delay_mask
from remac_ft.remac.losses import masked_loss
from remac_ft.remac.schedules import sample_delays
from remac_ft.vlash.offsets import future_state

METHOD = "ttrtc"


def ttrtc_delays(batch: int, q_min: int, q_max: int, device=None, generator=None) -> torch.Tensor:
    """d ~ U{q_min..q_max} for every sample, the whole interval from the first step."""
    return sample_delays(batch, 0.0, int(q_min), int(q_max), generator=generator, device=device, anneal=False)


def ttrtc_loss(policy: ChunkPolicy, batch: dict, q_min: int, q_max: int, weight: float = 1.0,
               delays: torch.Tensor | None = None, state_input: str = "measured",
               stats: dict | None = None) -> tuple[torch.Tensor, dict]:
    """The training-time RTC loss of one batch and its logs. ``policy`` must use per-token
    time (``policy.config.prefix_time == "clean"``); ``delays`` (B,) overrides the draw.
    ``state_input`` "committed" / "delta" (``remac.state_input``): for d > 0 the state input is
    the one the committed prefix ends in (VLASH's input, ``remac_ft.vlash.offsets``); needs the
    normalization ``stats``."""
    if getattr(policy.config, "prefix_time", "chunk") != "clean":
        raise ValueError("training-time RTC needs per-token time: call policy.enable_prefix_time() first")
    obs, actions, is_pad = batch_obs(batch), batch["actions"], batch["is_pad"]
    B, P, _ = actions.shape
    d = ttrtc_delays(B, q_min, q_max, device=actions.device) if delays is None else delays.to(actions.device)
    if state_input != "measured":
        if stats is None:
            raise ValueError("remac.state_input=committed|delta needs the normalization stats")
        st = {k: v.to(actions.device) for k, v in stats.items()}
        last = actions[torch.arange(B, device=actions.device), (d - 1).clamp(min=0)]
        obs = {**obs, "state": future_state(obs["state"], last, actions[:, 0], d > 0, st, state_input)}
    terms = policy.training_terms(obs, actions, delay=d, prefix_input="clean")
    mask = delay_mask(d, P) * (~is_pad).float()  # rows >= d, not padded
    L = masked_loss(terms.pred, terms.target, mask, terms.norm)
    loss = float(weight) * L
    if terms.extra is not None:
        loss = loss + float(weight) * terms.extra.mean()
    return loss, {"L_m": L.detach(), "d_mean": d.float().mean()}
