"""Policy checkpoints: safetensors weights + JSON config + safetensors stats + the recipe.

No pickle anywhere. A checkpoint directory::

    model.safetensors    the policy's state dict
    config.json          {"format": 1, "policy_type", "policy": {...}, "shape_meta": {...}, ...}
    stats.safetensors    normalization statistics (remac_ft.policies.normalize.KEYS)
    recipe.yaml          the resolved recipe that made it (optional)

Directories are written under a temporary name and renamed, so a crash leaves either the
old checkpoint or the new one, never half of one.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from pathlib import Path

from safetensors.torch import load_file, save_file

from remac_ft.policies.base import ChunkPolicy, ShapeMeta

FORMAT = 1
MODEL_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
STATS_FILE = "stats.safetensors"
RECIPE_FILE = "recipe.yaml"


class CheckpointError(ValueError):
    """A checkpoint that is missing, incomplete or does not match what reads it."""


@contextlib.contextmanager
def atomic_dir(final: str | Path):
    """Yield a temporary sibling directory that is renamed to ``final`` on success."""
    final_p = Path(final)
    final_p.parent.mkdir(parents=True, exist_ok=True)
    tmp = final_p.with_name(f".{final_p.name}.tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if final_p.exists():
        old = final_p.with_name(f".{final_p.name}.old-{os.getpid()}")
        os.replace(final_p, old)
        os.replace(tmp, final_p)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, final_p)


def write_policy_files(d: Path, policy: ChunkPolicy, stats: dict, recipe: dict | None = None,
                       extra: dict | None = None, state_dict: dict | None = None) -> None:
    sd = state_dict if state_dict is not None else policy.state_dict()
    save_file({k: v.detach().contiguous().cpu() for k, v in sd.items()}, str(d / MODEL_FILE))
    save_file({k: v.detach().contiguous().cpu().float() for k, v in stats.items()}, str(d / STATS_FILE))
    cfg = {
        "format": FORMAT,
        "policy_type": policy.policy_type,
        "policy": policy.config.to_dict(),
        "shape_meta": policy.shape_meta.to_dict(),
        **(extra or {}),
    }
    (d / CONFIG_FILE).write_text(json.dumps(cfg, indent=2))
    if recipe is not None:
        from omegaconf import OmegaConf

        (d / RECIPE_FILE).write_text(OmegaConf.to_yaml(OmegaConf.create(recipe)))


def save_policy(path: str | Path, policy: ChunkPolicy, stats: dict, recipe: dict | None = None,
                extra: dict | None = None, state_dict: dict | None = None) -> Path:
    with atomic_dir(path) as tmp:
        write_policy_files(tmp, policy, stats, recipe, extra, state_dict)
    return Path(path)


def read_config(path: str | Path) -> dict:
    p = Path(path)
    f = p / CONFIG_FILE
    if not f.exists():
        raise CheckpointError(
            f"{p} is not a policy checkpoint (no {CONFIG_FILE}); pass a run directory or the "
            f"checkpoint folder inside it (e.g. runs/NAME/policy)"
        )
    cfg = json.loads(f.read_text())
    if cfg.get("format") != FORMAT:
        raise CheckpointError(f"{p}: checkpoint format {cfg.get('format')} is not supported (expected {FORMAT})")
    return cfg


def load_policy(path: str | Path, map_location: str = "cpu") -> tuple[ChunkPolicy, dict, dict]:
    """Rebuild a policy with no recipe: returns (policy in eval mode, stats, config dict)."""
    from remac_ft.policies.registry import build_policy

    p = Path(path)
    cfg = read_config(p)
    for name in (MODEL_FILE, STATS_FILE):
        if not (p / name).exists():
            raise CheckpointError(f"{p}: incomplete checkpoint, {name} is missing")
    policy = build_policy(cfg["policy_type"], cfg["policy"], ShapeMeta.from_dict(cfg["shape_meta"]))
    sd = load_file(str(p / MODEL_FILE), device=map_location)
    missing, unexpected = policy.load_state_dict(sd, strict=False)
    if missing or unexpected:
        raise CheckpointError(
            f"{p}: weights do not match a {cfg['policy_type']} policy with this config "
            f"(missing {missing[:5]}, unexpected {unexpected[:5]})"
        )
    stats = load_file(str(p / STATS_FILE), device=map_location)
    policy.to(map_location).eval()  # load_state_dict copies into the freshly built (CPU) parameters
    return policy, stats, cfg


def weights_fingerprint(state_dict: dict) -> str:
    """A content hash of a state dict, used to check that an adapter meets its own base."""
    import hashlib

    h = hashlib.sha256()
    for k in sorted(state_dict):
        t = state_dict[k].detach().cpu().contiguous()
        h.update(k.encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.float().numpy().tobytes())
    return h.hexdigest()[:16]


def policy_fingerprint(policy) -> str:
    """The fingerprint a loaded policy is known by (the server's handshake, an A2C2 head's
    ``policy_fingerprint``): its weights', or, for an inference layout built from other
    weights (``remac.fused``: the gated adapter folded), the fingerprint of those weights."""
    fp = policy.__dict__.get("source_fingerprint")
    return fp if fp is not None else weights_fingerprint(policy.state_dict())
