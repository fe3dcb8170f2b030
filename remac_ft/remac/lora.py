"""peft LoRA around a chunking policy: wrap, check, save, load, merge.

The frozen base is the same module with the adapter disabled (``disable_adapter()``), so
no second copy of the policy is held. Merging folds the adapter into the base weights
and gives back a plain policy of the original class: no peft at inference, no latency.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from peft import LoraConfig, PeftModel, get_peft_model
from torch import nn

from remac_ft.checkpoint import CheckpointError
from remac_ft.policies.base import ChunkPolicy


def lora_config(targets, rank: int, alpha: float, dropout: float, modules_to_save=None,
                init_b: str = "zero") -> LoraConfig:
    """``init_b="random"``: peft's non-identity initialisation (A and B both random), as the
    released REMAC code starts its adapter; "zero" (peft's default) starts at the base."""
    if init_b not in ("zero", "random"):
        raise ValueError(f"init_b must be zero or random, got {init_b!r}")
    return LoraConfig(r=int(rank), lora_alpha=float(alpha), lora_dropout=float(dropout),
                      target_modules=targets, bias="none", modules_to_save=modules_to_save,
                      init_lora_weights=init_b == "zero")


def check_targets(policy: nn.Module, targets) -> list[str]:
    """Resolve and check target modules: each must exist and be an ``nn.Linear``."""
    if isinstance(targets, str):
        import re

        names = [n for n, _ in policy.named_modules() if re.fullmatch(targets, n)]
    else:
        mods = dict(policy.named_modules())
        names = []
        for t in targets:
            hits = [n for n in mods if n == t or n.endswith("." + t)]
            if not hits:
                raise ValueError(f"LoRA target {t!r} matches no module of {type(policy).__name__}")
            names += hits
    if not names:
        raise ValueError(f"LoRA targets {targets!r} match no module of {type(policy).__name__}")
    mods = dict(policy.named_modules())
    bad = [n for n in names if not isinstance(mods[n], nn.Linear)]
    if bad:
        raise ValueError(
            f"LoRA targets must be nn.Linear layers; {bad[:3]} are not (nn.MultiheadAttention is not "
            f"supported: peft's support for it is experimental and targeting out_proj trains nothing)"
        )
    return sorted(set(names))


def wrap_lora(policy: ChunkPolicy, rank: int = 4, alpha: float = 8.0, dropout: float = 0.0,
              targets=None, mask_embedding: bool = False, prefix_conditioning: bool = False,
              init_b: str = "zero") -> PeftModel:
    """LoRA on ``targets`` (default: the policy's ``default_lora_targets()``); all else frozen.

    ``mask_embedding`` adds the policy's zero-initialised mask embedding and trains it as a
    peft ``modules_to_save`` module: disabling the adapter restores the base exactly (the
    original, zero copy), merging keeps the trained one. ``prefix_conditioning`` does the
    same for ACT's prefix input (``prefix_in``: a linear projection and a 2-row embedding)."""
    save = []
    if mask_embedding:
        policy.enable_mask_embedding()
        save.append("mask_embed")
    if prefix_conditioning:
        policy.enable_prefix_conditioning()
        save.append("prefix_in")
    targets = check_targets(policy, targets if targets else policy.default_lora_targets())
    clash = [t for t in targets if any(f".{s}." in f".{t}." for s in save)]
    if clash:
        raise ValueError(f"LoRA targets {clash[:3]} lie inside {save}, which is trained whole (modules_to_save); "
                         f"leave them out of remac.target_modules")
    return get_peft_model(policy, lora_config(targets, rank, alpha, dropout, save or None, init_b))


def adapted_policy(model: PeftModel) -> ChunkPolicy:
    """The policy object inside a PeftModel (its Linear layers now carry the adapter)."""
    return model.base_model.model


def trainable_fraction(model: nn.Module) -> tuple[int, int]:
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    total = sum(p.numel() for p in model.parameters())
    return trainable, total


def missing_gradients(model: nn.Module) -> list[str]:
    """Names of trainable parameters whose .grad is None after a backward pass.

    (LoRA's A matrices get exactly zero gradient on the first step because B starts at
    zero; that is connected, not missing. None means the parameter is not in the graph.)
    """
    return [n for n, p in model.named_parameters() if p.requires_grad and p.grad is None]


def save_adapter(model: PeftModel, directory: Path) -> None:
    model.save_pretrained(str(directory), safe_serialization=True)


def load_adapter(policy: ChunkPolicy, directory: Path) -> PeftModel:
    directory = Path(directory)
    if not (directory / "adapter_config.json").exists():
        raise CheckpointError(f"{directory}: no LoRA adapter (adapter_config.json missing)")
    cfg = json.loads((directory / "adapter_config.json").read_text())
    targets = cfg.get("target_modules") or []
    names = [n for n, _ in policy.named_modules()]
    if isinstance(targets, str):  # a regex
        import re

        absent = [] if any(re.fullmatch(targets, n) for n in names) else [targets]
    else:  # peft stores names or name suffixes
        absent = [t for t in targets if not any(n == t or n.endswith("." + t) for n in names)]
    if absent:
        raise CheckpointError(
            f"{directory}: adapter targets {absent[:3]} do not exist in this {type(policy).__name__}; "
            f"the adapter was trained on a different policy"
        )
    return PeftModel.from_pretrained(policy, str(directory), is_trainable=False)


@torch.no_grad()
def merge(model: PeftModel) -> ChunkPolicy:
    """Fold LoRA into the base weights; returns a plain policy of the original class."""
    merged = model.merge_and_unload()
    leftover = [n for n, _ in merged.named_modules() if "lora_" in n]
    if leftover:
        raise RuntimeError(f"merge left LoRA modules behind: {leftover[:3]}")
    return merged
