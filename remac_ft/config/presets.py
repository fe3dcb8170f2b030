"""Named finetune recipes: ``remac.preset=paper|best|official`` resolves to documented keys.

``best`` depends on the policy: the flow keys below were chosen on flow; diffusion's own
validation chose other ones (``POLICY_PRESETS``).

A preset is a table of ordinary keys; it fills only the keys that the recipe and the
command line leave unset (explicit keys win), and the resolved recipe a run saves holds
the resulting keys, so re-reading it gives the same configuration.

``paper`` is the schema's defaults for these keys: the paper's REMAC, unchanged, and the
default of every recipe except the delay-sensitive flow and diffusion ones. ``best`` is the
combination issue 13's comparison chose on the *validation* seeds of the delay-sensitive flow
variant (``remac-ft study run method_comparison stage=select``; docs/results/method_comparison.md)
among the provisional keys below and each of them put back; those recipes
(``{flow,diffusion}_transfer_cube_dyn``) set ``remac.preset: best``. Each key undoes one
measured loss of the paper's method:

* ``remac.anneal_delays`` stays ``true`` (the paper's): the provisional preset turned it off
  (ACT, h = 4: +0.12 to +0.30 at d = 0-2 without annealing), but on the delay-sensitive flow
  variant's validation seeds annealing measured 0.90 against 0.88 without it, at every d level or
  better; with the other three keys the first rows are trained (the failure at small d was the
  start A^0 = A_p, not the annealing);
* ``remac.self_cond_rows=prefix``: A~ in every row trains diffusion on the base's own
  samples (-0.11 at d = 0; prefix-only self-conditioning recovers it; flow unchanged);
* ``sampling.init=noise``: A^0 = A_p is a start the flow's velocity field never trained
  from (0.08 vs 0.73 at d = 0, flow h = 4);
* ``remac.prefix_time=clean``: the held prefix rows carry the clean time (per-token time),
  so the model is told which rows are given; SPEC section 9's conditioning (validation,
  flow: the chunk's time instead loses 0.04 at d = 2-4). ACT has no time, so for ACT the
  preset leaves it at "chunk" and ``best`` is not measured there.
"""

from __future__ import annotations

PRESETS: dict[str, dict[str, object]] = {
    "paper": {
        "remac.prefix_mask": True,
        "remac.curriculum": True,
        "remac.delta_loss": True,
        "remac.anneal_delays": True,
        "remac.self_cond_rows": "all",
        "remac.prefix_time": "chunk",
        "sampling.init": "prefix",
    },
    "best": {
        "remac.prefix_mask": True,
        "remac.curriculum": True,
        "remac.delta_loss": True,
        "remac.anneal_delays": True,  # the paper's annealing: validation 0.90 vs 0.88 without it
        "remac.self_cond_rows": "prefix",
        "remac.prefix_time": "clean",
        "sampling.init": "noise",
    },
    # The authors' released Kinetix code (hatchetProject/REMAC, src_lora/; SPEC section 11),
    # read and re-implemented: the delay-gated adapter with the mask input, random B, dropout
    # 0.1 after A; every row of the training input noised (A_init over the whole chunk); the
    # Charbonnier flow term + Delta + a 0.01 keep term; d annealed per epoch (32 epochs, floor);
    # sigma = the released piecewise schedule of most levels (1 held, then linear to 0);
    # constant lr, no warm-up, weight decay 1e-2, clip 10; EMA 0.999 evaluated; sampling from
    # A^0 = A_p with the prefix clamped. Per-level schedules (uniform d, sigma 1 throughout)
    # are the Kinetix recipes' comments (docs/results/official_remac.md).
    "official": {
        "remac.prefix_mask": True,
        "remac.curriculum": True,
        "remac.delta_loss": True,
        "remac.anneal_delays": True,
        "remac.self_cond_rows": "all",
        "remac.prefix_time": "chunk",
        "remac.prefix_input": "noisy",
        "remac.adapter_gate": "mask",
        "remac.mask_proj": True,
        "remac.lora_init_b": "random",
        "remac.lora_dropout": 0.1,
        "remac.keep_loss": 0.01,
        "remac.charbonnier": True,
        "remac.ema": 0.999,
        "remac.schedule_epochs": 32,
        "remac.sigma_schedule": "ramp_hold",
        "remac.sigma_value": 1.0,
        "remac.sigma_warmup": 0.125,
        "remac.sigma_hold": 0.15,
        "remac.sigma_final": 0.0,
        "remac.train.optim.schedule": "constant",
        "remac.train.optim.warmup_steps": 0,
        "remac.train.optim.weight_decay": 0.01,
        "remac.train.optim.grad_clip": 10.0,
        "sampling.init": "prefix",
    },
}

#: (preset, policy type) -> the keys a policy's own validation stage chose differently.
#: Diffusion (``remac-ft study run method_comparison stage=diffusion_select``, validation seeds):
#: every REMAC training term off, the held prefix at the chunk's time, i.e. a plain LoRA
#: finetune sampled with the executed prefix held. With the terms on, the finetune moves
#: the d = 0 chunk ~10x further from the base (``benchmarks/row_error.py``) and loses at
#: d = 0 and at h = d (docs/results/method_comparison.md).
POLICY_PRESETS: dict[tuple[str, str], dict[str, object]] = {
    ("best", "diffusion"): {
        "remac.prefix_mask": False,
        "remac.curriculum": False,
        "remac.delta_loss": False,
        "remac.prefix_time": "chunk",
    },
}


def preset_keys(name: str, policy_type: str | None = None) -> dict[str, object]:
    """The keys preset ``name`` sets for a policy of ``policy_type``; ValueError naming the
    valid presets."""
    if name not in PRESETS:
        raise ValueError(f"remac.preset must be one of {', '.join(PRESETS)}, got {name!r}")
    return {**PRESETS[name], **POLICY_PRESETS.get((name, str(policy_type)), {})}
