"""What `ckpt=` may point at, and how evaluation loads it.

Accepted: a run directory (``<run>/base`` and optionally ``<run>/remac``), a REMAC output
directory (``<run>/remac``), a policy checkpoint (``<run>/base``), or a merged checkpoint
(``<run>/merged``, a plain policy checkpoint whose config records it came from REMAC).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from remac_ft.checkpoint import CONFIG_FILE, RECIPE_FILE, CheckpointError, load_policy
from remac_ft.remac.export import REMAC_DIR, is_remac_dir, load_remac_merged


@dataclass
class LoadedRun:
    path: Path
    base: tuple | None = None  # (policy, stats)
    remac: tuple | None = None  # (merged policy, stats)
    q_max: int | None = None
    task: dict = field(default_factory=dict)
    data_seeds: list[int] = field(default_factory=list)
    recipe: dict | None = None
    sampling: dict | None = None


def _recipe(d: Path) -> dict | None:
    f = d / RECIPE_FILE
    if not f.exists():
        return None
    from omegaconf import OmegaConf

    return OmegaConf.to_container(OmegaConf.load(f))


def _policy_entry(d: Path, run: LoadedRun) -> None:
    policy, stats, cfg = load_policy(d)
    run.data_seeds = run.data_seeds or list(cfg.get("data_seeds", []))
    run.recipe = run.recipe or _recipe(d)
    if "remac" in cfg:  # a merged REMAC checkpoint
        run.remac = (policy, stats)
        run.q_max = int(cfg.get("q_max", cfg["remac"].get("q_max")))
        run.sampling = cfg.get("sampling")
    else:
        run.base = (policy, stats)


def _remac_entry(d: Path, run: LoadedRun) -> None:
    policy, stats, cfg = load_remac_merged(d)
    run.remac = (policy, stats)
    run.q_max = int(cfg["remac"]["q_max"])
    run.sampling = cfg.get("sampling")
    run.recipe = run.recipe or _recipe(d)
    base_dir = (d / cfg["base"]).resolve()
    if run.base is None and (base_dir / CONFIG_FILE).exists():
        _policy_entry(base_dir, run)


def load_run(path: str | Path) -> LoadedRun:
    p = Path(path)
    run = LoadedRun(path=p)
    if (p / CONFIG_FILE).exists():
        if json.loads((p / CONFIG_FILE).read_text()).get("kind") == "remac":
            _remac_entry(p, run)
        else:
            _policy_entry(p, run)
    elif (p / "base" / CONFIG_FILE).exists():
        _policy_entry(p / "base", run)
        if is_remac_dir(p / REMAC_DIR):
            _remac_entry(p / REMAC_DIR, run)
    else:
        raise CheckpointError(
            f"{p} is neither a run directory (with base/) nor a checkpoint (with {CONFIG_FILE}); "
            f"train one with `remac-ft pretrain recipe=...` or `remac-ft fit recipe=...`"
        )
    some = run.base or run.remac
    sm = some[0].shape_meta
    task = dict((run.recipe or {}).get("task") or {})
    task.setdefault("name", "transfer_cube")
    task.setdefault("obs", "pixels" if sm.cameras else "state")
    task.setdefault("cameras", list(sm.cameras) or ["top"])
    task.setdefault("image_size", list(sm.image_size))
    task.setdefault("episode_len", 400)
    run.task = task
    return run
