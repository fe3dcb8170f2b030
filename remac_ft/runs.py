"""What `ckpt=` may point at, and how evaluation loads it.

Accepted: a run directory (``<run>/base`` and optionally ``<run>/remac`` and
``<run>/ttrtc``), a REMAC or training-time RTC output directory, a policy checkpoint
(``<run>/base``), or a merged checkpoint (``<run>/merged``, a plain policy checkpoint whose
config records the finetune it came from). The finetuned policies load merged, one per
method: ``remac`` (the REMAC finetune) and ``ttrtc``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from remac_ft.checkpoint import CONFIG_FILE, RECIPE_FILE, CheckpointError, load_policy
from remac_ft.remac.export import REMAC_DIR, TTRTC_DIR, VLASH_DIR, finetune_method, is_remac_dir, load_remac_merged


@dataclass
class LoadedRun:
    path: Path
    base: tuple | None = None  # (policy, stats)
    remac: tuple | None = None  # (merged policy, stats)
    q_max: int | None = None
    ttrtc: tuple | None = None  # (merged training-time RTC policy, stats)
    ttrtc_q_max: int | None = None
    task: dict = field(default_factory=dict)
    data_seeds: list[int] = field(default_factory=list)
    recipe: dict | None = None
    sampling: dict | None = None
    vlash: tuple | None = None  # (merged VLASH finetune, stats)
    vlash_q_max: int | None = None
    a2c2: dict = field(default_factory=dict)  # A2C2 heads by the policy they correct: role -> (head, stats, cfg)
    layout: dict | None = None  # task.name=dataset: the dataset's features, names and fps (remac_ft.tasks.generic)


def _recipe(d: Path) -> dict | None:
    f = d / RECIPE_FILE
    if not f.exists():
        return None
    from omegaconf import OmegaConf

    return OmegaConf.to_container(OmegaConf.load(f))


def _policy_entry(d: Path, run: LoadedRun) -> None:
    policy, stats, cfg = load_policy(d)
    run.data_seeds = run.data_seeds or list(cfg.get("data_seeds", []))
    run.layout = run.layout or cfg.get("layout")
    run.recipe = run.recipe or _recipe(d)
    if "remac" in cfg:  # a merged REMAC (or training-time RTC) checkpoint
        _finetuned(run, cfg["remac"], (policy, stats), int(cfg.get("q_max", cfg["remac"].get("q_max"))))
        run.sampling = run.sampling or cfg.get("sampling")
    else:
        run.base = (policy, stats)


def _finetuned(run: LoadedRun, remac_cfg: dict, entry: tuple, q_max: int) -> None:
    if finetune_method(remac_cfg) == "ttrtc":
        run.ttrtc, run.ttrtc_q_max = entry, q_max
        # remac.state_input: read by the strategies (the state of a query with a held prefix)
        entry[0].state_input = str(remac_cfg.get("state_input", "measured") or "measured")
    elif finetune_method(remac_cfg) == "vlash":
        run.vlash, run.vlash_q_max = entry, q_max
        entry[0].vlash_state = str(remac_cfg.get("vlash_state", "action"))  # read by the vlash strategy
    else:
        run.remac, run.q_max = entry, q_max


def _remac_entry(d: Path, run: LoadedRun) -> None:
    policy, stats, cfg = load_remac_merged(d)
    _finetuned(run, cfg["remac"], (policy, stats), int(cfg["remac"]["q_max"]))
    run.sampling = run.sampling or cfg.get("sampling")
    run.recipe = run.recipe or _recipe(d)
    base_dir = (d / cfg["base"]).resolve()
    if run.base is None and (base_dir / CONFIG_FILE).exists():
        _policy_entry(base_dir, run)


def _heads(p: Path, run: LoadedRun) -> None:
    """RUN/a2c2/<role> heads, each checked against the policy it was trained on."""
    from remac_ft.a2c2.store import ROLES, head_dir, is_head_dir, load_head, train_hint
    from remac_ft.checkpoint import policy_fingerprint

    for role in ROLES:
        d = head_dir(p, role)
        entry = getattr(run, role)
        if not is_head_dir(d) or entry is None:
            continue
        head, stats, cfg = load_head(d)
        fp = policy_fingerprint(entry[0])
        if fp != cfg["policy_fingerprint"]:
            raise CheckpointError(
                f"A2C2 head {d} was trained on a {role} policy with fingerprint {cfg['policy_fingerprint']}, "
                f"but the run's {role} policy has fingerprint {fp} (retrained or replaced); retrain the head "
                f"with {train_hint(role, p, recipe=False)}"
            )
        run.a2c2[role] = (head, stats, cfg)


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
        for sub in (REMAC_DIR, TTRTC_DIR, VLASH_DIR):
            if is_remac_dir(p / sub):
                _remac_entry(p / sub, run)
    else:
        raise CheckpointError(
            f"{p} is neither a run directory (with base/) nor a checkpoint (with {CONFIG_FILE}); "
            f"train one with `remac-ft pretrain recipe=...` or `remac-ft fit recipe=...`"
        )
    _heads(p, run)
    some = run.base or run.remac or run.ttrtc or run.vlash
    sm = some[0].shape_meta
    task = dict((run.recipe or {}).get("task") or {})
    task.setdefault("name", "transfer_cube")
    task.setdefault("obs", "pixels" if sm.cameras else "state")
    task.setdefault("cameras", list(sm.cameras) or ["top"])
    task.setdefault("image_size", list(sm.image_size))
    task.setdefault("episode_len", 400)
    run.task = task
    return run
