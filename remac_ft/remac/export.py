"""REMAC run outputs: the adapter with everything needed to rebuild the adapted policy.

``<run_dir>/remac/``::

    adapter/              peft adapter (adapter_model.safetensors + adapter_config.json)
    config.json           {"format": 1, "kind": "remac", "base": <path>, "base_fingerprint",
                           "remac": {...}, "sampling": {...}, "metrics": {...}}
    stats.safetensors     the base's normalization statistics (the data are the same)
    recipe.yaml           the resolved recipe

The base is referenced, not copied, and checked by content fingerprint when loaded: an
adapter never silently meets a different base. A training-time RTC finetune
(``remac.method=ttrtc``) has the same layout in ``<run_dir>/ttrtc/``, so one run can hold
both and one evaluation compare them.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from safetensors.torch import load_file, save_file

from remac_ft.checkpoint import (
    CONFIG_FILE, FORMAT, RECIPE_FILE, STATS_FILE, CheckpointError, atomic_dir, load_policy, weights_fingerprint,
)
from remac_ft.remac.lora import adapted_policy, load_adapter, merge, save_adapter

REMAC_DIR = "remac"
TTRTC_DIR = "ttrtc"
VLASH_DIR = "vlash"  # remac_ft.vlash: VLASH's offset finetune, the same layout
ADAPTER_DIR = "adapter"
#: remac.method -> the run subdirectory its finetune writes
FINETUNE_DIRS = {"remac": REMAC_DIR, "ttrtc": TTRTC_DIR, "vlash": VLASH_DIR}


def finetune_dir(method: str) -> str:
    if method not in FINETUNE_DIRS:
        raise ValueError(f"remac.method must be one of {', '.join(FINETUNE_DIRS)}, got {method!r}")
    return FINETUNE_DIRS[method]


def finetune_method(remac_cfg: dict) -> str:
    """The method a saved finetune ran ("remac" for adapters saved before ttrtc existed)."""
    return str(remac_cfg.get("method", "remac"))


def uses_prefix_time(remac_cfg: dict) -> bool:
    """Whether the finetuned policy conditions the held prefix rows on the clean time."""
    return finetune_method(remac_cfg) == "ttrtc" or remac_cfg.get("prefix_time", "chunk") == "clean"


def save_remac(path: Path, peft_model, stats: dict, base_dir: Path, base_fingerprint: str, remac_cfg: dict,
               sampling_cfg: dict, metrics: dict, recipe: dict | None = None, gate=None) -> Path:
    path = Path(path)
    with atomic_dir(path) as tmp:
        save_adapter(peft_model, tmp / ADAPTER_DIR)
        if gate is not None:  # the delay-gated adapter's mask_proj layers (remac_ft/remac/gate.py)
            gate.save(tmp / ADAPTER_DIR)
        save_file({k: v.contiguous().cpu().float() for k, v in stats.items()}, str(tmp / STATS_FILE))
        base_rel = os.path.relpath(Path(base_dir).resolve(), path.resolve())
        cfg = {"format": FORMAT, "kind": "remac", "base": base_rel, "base_fingerprint": base_fingerprint,
               "remac": remac_cfg, "sampling": sampling_cfg, "metrics": metrics}
        (tmp / CONFIG_FILE).write_text(json.dumps(cfg, indent=2))
        if recipe is not None:
            from omegaconf import OmegaConf

            (tmp / RECIPE_FILE).write_text(OmegaConf.to_yaml(OmegaConf.create(recipe)))
    return path


def is_remac_dir(path: Path) -> bool:
    f = Path(path) / CONFIG_FILE
    return f.exists() and json.loads(f.read_text()).get("kind") == "remac"


def load_remac(path: Path, base_dir: Path | None = None):
    """Rebuild the adapted policy: returns (PeftModel, stats, remac config dict, base_dir).

    Raises CheckpointError if the base found at ``base_dir`` (default: the recorded one)
    is not the base the adapter was trained on.
    """
    path = Path(path)
    if not is_remac_dir(path):
        raise CheckpointError(f"{path} is not a REMAC output directory (config.json with kind=remac)")
    cfg = json.loads((path / CONFIG_FILE).read_text())
    base_dir = Path(base_dir) if base_dir else (path / cfg["base"]).resolve()
    if not (base_dir / CONFIG_FILE).exists():
        raise CheckpointError(f"{path}: its base policy {base_dir} is missing; the adapter needs it")
    policy, _, _ = load_policy(base_dir)
    fp = weights_fingerprint(policy.state_dict())
    if fp != cfg["base_fingerprint"]:
        raise CheckpointError(
            f"adapter {path} was trained on a base with fingerprint {cfg['base_fingerprint']}, but "
            f"{base_dir} has fingerprint {fp}: the base does not match (retrained or replaced); "
            f"rerun `remac-ft fit` against this base"
        )
    if cfg["remac"].get("mask_embedding"):
        policy.enable_mask_embedding()  # zero-initialised; the adapter holds the trained copy
    if uses_prefix_time(cfg["remac"]):
        policy.enable_prefix_time()  # no weights: how the held rows' time is given
    if cfg["remac"].get("prefix_conditioning"):
        policy.enable_prefix_conditioning()  # likewise (ACT's prefix input)
    model = load_adapter(policy, path / ADAPTER_DIR)
    if is_gated(cfg["remac"]):
        from remac_ft.remac.gate import attach_gate

        attach_gate(adapted_policy(model), bool(cfg["remac"].get("mask_proj")),
                    float(cfg["remac"].get("lora_dropout", 0.0))).load(path / ADAPTER_DIR)
    model.eval()
    stats = load_file(str(path / STATS_FILE))
    return model, stats, cfg, base_dir


def is_gated(remac_cfg: dict) -> bool:
    """Whether the finetune is the released code's delay-gated adapter (``remac.adapter_gate=mask``)."""
    return str(remac_cfg.get("adapter_gate", "none")) == "mask"


def load_remac_merged(path: Path):
    """The adapted policy for evaluation: (policy, stats, cfg). Merged into plain weights,
    except a delay-gated adapter (merging would change the prefix rows), which is folded
    into per-row layers (``fused.fuse_gated``: the gated outputs at half the hooked cost)."""
    model, stats, cfg, _ = load_remac(path)
    if is_gated(cfg["remac"]):
        from remac_ft.remac.fused import fuse_gated

        gated = adapted_policy(model)
        fp = weights_fingerprint(gated.state_dict())  # the trained weights' name, kept by the fused layout
        return fuse_gated(model, gated.row_gate, source_fingerprint=fp), stats, cfg
    return merge(model).eval(), stats, cfg

