"""A trained A2C2 head on disk, beside the run: ``RUN/a2c2/<policy>/``::

    model.safetensors   the head's weights
    stats.safetensors   the normalization statistics of the policy it corrects
    config.json         {"format": 1, "kind": "a2c2", "on": "base"|"remac"|"ttrtc",
                         "head": {...}, "policy_fingerprint": ..., "metrics": {...}}
    recipe.yaml         the resolved recipe

``<policy>`` is the policy whose chunks it was trained on (``a2c2.on``). The head is bound to
that policy by a content fingerprint of its weights (the merged weights for a finetune): a head
never silently corrects a policy it was not trained against. No pickle anywhere.
"""

from __future__ import annotations

import json
from pathlib import Path

from safetensors.torch import load_file, save_file

from remac_ft.a2c2.head import A2C2Head
from remac_ft.checkpoint import CONFIG_FILE, FORMAT, MODEL_FILE, RECIPE_FILE, STATS_FILE, CheckpointError, atomic_dir

A2C2_DIR = "a2c2"
#: the policies a head can be trained on (the run's roles)
ROLES = ("base", "remac", "ttrtc")
#: a2c2.on -> the eval method that uses the head
METHOD_OF = {"base": "a2c2", "remac": "remac+a2c2", "ttrtc": "ttrtc+a2c2"}


def train_hint(on: str, run_dir: str | Path = "RUN", recipe: bool = True) -> str:
    """The command that trains the head on the ``on`` policy of ``run_dir`` (for error messages)."""
    flag = "" if on == "base" else f" a2c2.on={on}"
    return f"`remac-ft fit{' recipe=NAME' if recipe else ''} run_dir={run_dir} remac.method=a2c2{flag}`"


def head_dir(run_dir: str | Path, on: str) -> Path:
    if on not in ROLES:
        raise ValueError(f"a2c2.on must be one of {', '.join(ROLES)}, got {on!r}")
    return Path(run_dir) / A2C2_DIR / on


def save_head(path: Path, head: A2C2Head, stats: dict, on: str, fingerprint: str, metrics: dict,
              recipe: dict | None = None) -> Path:
    with atomic_dir(path) as tmp:
        save_file({k: v.detach().contiguous().cpu() for k, v in head.state_dict().items()}, str(tmp / MODEL_FILE))
        save_file({k: v.detach().contiguous().cpu().float() for k, v in stats.items()}, str(tmp / STATS_FILE))
        cfg = {"format": FORMAT, "kind": "a2c2", "on": on, "head": head.config(),
               "policy_fingerprint": fingerprint, "metrics": metrics}
        (tmp / CONFIG_FILE).write_text(json.dumps(cfg, indent=2))
        if recipe is not None:
            from omegaconf import OmegaConf

            (tmp / RECIPE_FILE).write_text(OmegaConf.to_yaml(OmegaConf.create(recipe)))
    return Path(path)


def is_head_dir(path: Path) -> bool:
    f = Path(path) / CONFIG_FILE
    return f.exists() and json.loads(f.read_text()).get("kind") == "a2c2"


def load_head(path: Path) -> tuple[A2C2Head, dict, dict]:
    """(head in eval mode, stats, config dict)."""
    path = Path(path)
    if not is_head_dir(path):
        raise CheckpointError(f"{path} is not an A2C2 head (config.json with kind=a2c2)")
    cfg = json.loads((path / CONFIG_FILE).read_text())
    for name in (MODEL_FILE, STATS_FILE):
        if not (path / name).exists():
            raise CheckpointError(f"{path}: incomplete A2C2 head, {name} is missing")
    h = cfg["head"]
    head = A2C2Head(h["state_dim"], h["action_dim"], h["chunk_size"], tuple(h["hidden"]))
    head.load_state_dict(load_file(str(path / MODEL_FILE)))
    return head.eval(), load_file(str(path / STATS_FILE)), cfg
