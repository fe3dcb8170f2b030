"""`remac-ft merge`: fold the REMAC adapter into the base weights and export a plain
checkpoint of the original policy class (loads without peft; same latency as the base)."""

from __future__ import annotations

from pathlib import Path

import torch

from remac_ft.checkpoint import CheckpointError, read_config, save_policy
from remac_ft.policies.base import ChunkPolicy
from remac_ft.remac.export import REMAC_DIR, TTRTC_DIR, is_gated, is_remac_dir, load_remac
from remac_ft.remac.gate import merge_ungated
from remac_ft.remac.lora import adapted_policy, merge

TOLERANCE = 1e-5


def find_remac_dir(path: str | Path) -> Path:
    """The adapter directory at ``path``: itself, else RUN/remac, else RUN/ttrtc (pass
    ckpt=RUN/ttrtc to merge a run's training-time RTC finetune when it also has remac/)."""
    p = Path(path)
    for cand in (p, p / REMAC_DIR, p / TTRTC_DIR):
        if is_remac_dir(cand):
            return cand
    raise CheckpointError(
        f"{p} holds no REMAC adapter (looked for {p}/config.json, {p}/{REMAC_DIR}/config.json and "
        f"{p}/{TTRTC_DIR}/config.json with kind=remac); run `remac-ft fit recipe=...` first"
    )


def default_merged_dir(adapter_dir: Path) -> Path:
    """RUN/merged for RUN/remac; RUN/merged_<name> for any other adapter (RUN/ttrtc)."""
    name = "merged" if adapter_dir.name == REMAC_DIR else f"merged_{adapter_dir.name}"
    return adapter_dir.parent / name


def probe_batch(policy: ChunkPolicy, batch: int = 8, seed: int = 0) -> dict:
    """A fixed batch of normalized observations, prefixes and noise for output comparisons."""
    g = torch.Generator().manual_seed(seed)
    sm = policy.shape_meta
    obs = {"state": torch.randn(batch, sm.state_dim, generator=g)}
    if sm.cameras:
        obs["images"] = torch.rand(batch, len(sm.cameras), 3, *sm.image_size, generator=g)
    prefix = torch.randn(batch, policy.chunk_size, policy.action_dim, generator=g)
    actions = torch.randn(batch, policy.chunk_size, policy.action_dim, generator=g)
    return {"obs": obs, "prefix": prefix, "actions": actions}


@torch.no_grad()
def policy_outputs(policy: ChunkPolicy, probe: dict, noise: dict | None = None) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Sampled chunk (fixed generator) and training prediction (fixed noise) of a policy."""
    policy.eval()
    chunk = policy.predict_chunk(probe["obs"], probe["prefix"], 2, method="hold",
                                 generator=torch.Generator().manual_seed(1))
    terms = policy.training_terms(probe["obs"], probe["actions"], noise=noise)
    return chunk, terms.pred, terms.noise


def run_merge(cfg) -> Path:
    if not cfg.ckpt:
        raise CheckpointError("merge needs ckpt=RUN_DIR (a run with a REMAC adapter)")
    remac_dir = find_remac_dir(cfg.ckpt)
    model, stats, rcfg, base_dir = load_remac(remac_dir)
    out = Path(cfg.out) if cfg.out else default_merged_dir(remac_dir)
    probe = probe_batch(adapted_policy(model))
    gated = is_gated(rcfg["remac"])
    if gated:
        merged, diff, extra_gate = _merge_gated(model, probe)
    else:
        chunk_a, pred_a, noise = policy_outputs(adapted_policy(model), probe)
        merged = merge(model)
        chunk_m, pred_m, _ = policy_outputs(merged, probe, noise)
        diff = max((chunk_a - chunk_m).abs().max().item(), (pred_a - pred_m).abs().max().item())
        extra_gate = {}
    print(f"[remac-ft] merged vs adapted outputs{' at d = 0' if gated else ''}: max |difference| = {diff:.3e} "
          f"(limit {TOLERANCE:g})")
    if diff > TOLERANCE:
        raise RuntimeError(f"merged model differs from the adapted model by {diff:.3e} > {TOLERANCE:g}")
    base_cfg = read_config(base_dir)
    extra = {**extra_gate,
        "merged_from": str(remac_dir), "remac": rcfg["remac"], "sampling": rcfg.get("sampling"),
        "q_max": int(rcfg["remac"]["q_max"]), "merge_max_abs_diff": diff,
        "data_seeds": base_cfg.get("data_seeds", []), "data_dir": base_cfg.get("data_dir"),
        **({"layout": base_cfg["layout"]} if "layout" in base_cfg else {}),  # task.name=dataset: the wire spec
    }
    recipe = None
    rpath = remac_dir / "recipe.yaml"
    if rpath.exists():
        from omegaconf import OmegaConf

        recipe = OmegaConf.to_container(OmegaConf.load(rpath))
    save_policy(out, merged, stats, recipe=recipe, extra=extra)
    if gated:
        print(f"[remac-ft] wrote the MERGED-UNGATED checkpoint to {out} (the adapter with m = 1 in every row: "
              f"the base's cost, exact at d = 0); the gated adapter, which evaluation uses, stays in {remac_dir}")
    else:
        print(f"[remac-ft] merged checkpoint written to {out}")
    return out


@torch.no_grad()
def _merge_gated(model, probe: dict) -> tuple[ChunkPolicy, float, dict]:
    """A delay-gated adapter (remac_ft/remac/gate.py) merged with its gate open: equal to the
    gated model where no row is held (d = 0); with a held prefix they differ, and by how much
    is measured on the probe batch and recorded."""
    gated = adapted_policy(model).eval()
    gen = lambda: torch.Generator().manual_seed(1)  # noqa: E731
    d0_g = gated.predict_chunk(probe["obs"], None, 0, method="none", generator=gen())
    held_g = gated.predict_chunk(probe["obs"], probe["prefix"], 2, method="hold", generator=gen())
    merged = merge_ungated(model, gated.row_gate).eval()
    d0_m = merged.predict_chunk(probe["obs"], None, 0, method="none", generator=gen())
    held_m = merged.predict_chunk(probe["obs"], probe["prefix"], 2, method="hold", generator=gen())
    diff0 = (d0_g - d0_m).abs().max().item()
    diff_held = (held_g - held_m).abs().max().item()
    print(f"[remac-ft] gated vs merged-ungated with a held prefix (d = 2, probe batch): max |difference| = "
          f"{diff_held:.3e}, mean {(held_g - held_m).abs().mean().item():.3e}")
    return merged, diff0, {"adapter_gate": "mask", "merged_ungated": True, "gated_vs_merged_d2_max_abs": diff_held}

