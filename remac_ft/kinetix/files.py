"""An expert run's files on disk, readable without JAX: ``ppo`` writes them, and the recipe
pipeline and the study engine read them to decide whether an expert is done."""

from __future__ import annotations

import json
from pathlib import Path

STATE_FILE, CONFIG_FILE, METRICS_FILE, POLICY_DIR = "train_state.safetensors", "config.json", "metrics.jsonl", "policies"


def expert_reached(expert_dir: str | Path) -> int:
    """The env steps of the run's last checkpoint (0: none yet), from that file's metadata alone.
    A checkpoint is a policy file then the training state: both must exist."""
    d = Path(expert_dir)
    last = sorted((d / POLICY_DIR).glob("update_*.safetensors"))
    if not (d / STATE_FILE).exists() or not last:
        return 0
    from safetensors import safe_open

    with safe_open(str(last[-1]), framework="numpy") as f:
        return int(json.loads((f.metadata() or {}).get("env_steps", "0")))
