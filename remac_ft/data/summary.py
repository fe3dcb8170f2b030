"""What `remac-ft data info` prints about a dataset: its episodes and the statistics a recipe
would train with (the training split's normalization), for either format.

The statistics come from the same ``load_episodes`` / ``split_episodes`` / ``compute_stats``
calls as ``ChunkDataModule``, so two directories that print the same digest give a
policy the same split and the same normalization, whatever their formats.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from remac_ft.data.dataset import load_episodes, split_episodes
from remac_ft.policies.normalize import KEYS, compute_stats


def split_statistics(directory: str | Path, obs_mode: str, fmt: str = "auto", task: str | None = None,
                     val_fraction: float = 0.1, split_seed: int = 0, cameras: tuple[str, ...] = (),
                     episodes=None) -> dict:
    """``episodes``: already loaded by the task's kind (``remac_ft.tasks``), as training reads them."""
    if episodes is None:
        from remac_ft.envs.factory import action_dim, is_kinetix_task

        adim = action_dim(task) if task and is_kinetix_task(task) else 14  # Kinetix levels: their own size
        episodes = load_episodes(directory, obs_mode, cameras, adim, fmt=fmt, task=task, load_images=False)
    eps = episodes
    train, val = split_episodes(len(eps.actions), val_fraction, split_seed)
    stats = compute_stats(np.concatenate([eps.states[i] for i in train]),
                          np.concatenate([eps.actions[i] for i in train]))
    return {"episodes": len(eps.actions), "train": train, "val": val, "stats": stats, "seeds": eps.seeds,
            "lengths": [len(a) for a in eps.actions], "raw_digest": raw_digest(eps)}


def stats_digest(stats: dict) -> str:
    """sha256 of the float32 statistics (state mean/std, action mean/std, in that order)."""
    h = hashlib.sha256()
    for k in KEYS:
        h.update(np.ascontiguousarray(stats[k].numpy(), dtype=np.float32).tobytes())
    return h.hexdigest()


def raw_digest(eps) -> str:
    """sha256 of every episode's float32 states and actions, in order."""
    h = hashlib.sha256()
    for s, a in zip(eps.states, eps.actions):
        h.update(np.ascontiguousarray(s, np.float32).tobytes())
        h.update(np.ascontiguousarray(a, np.float32).tobytes())
    return h.hexdigest()


def manifest_summary(m: dict | None, attrs: list[dict]) -> str:
    """The ``manifest:`` line of ``data info``. A ``data generate`` manifest records the seeds
    tried and kept; a Kinetix recording (``remac_ft.kinetix.demos``) keeps every episode,
    solved or not, so its line gives the episodes on disk and how many the level marks
    solved (from the episodes' ``solved`` attribute) instead of tried / kept."""
    if m is None:
        return "manifest:  none (episodes not made by `remac-ft data generate`)"
    wall = f"wall time {m.get('wall_time_s', 0.0):.1f} s"
    if "tried" in m or "kept" in m:
        return (f"manifest:  tried {len(m.get('tried', []))}, kept {len(m.get('kept', []))}, "
                f"scripted successes {len(m.get('scripted_success', []))}, {wall}")
    if "level" in m:
        solved = [a["solved"] for a in attrs if "solved" in a]
        experts = sorted({c["expert_seed"] for c in m.get("checkpoints", [])})
        return (f"manifest:  Kinetix level {m['level']}: {len(attrs)} episodes, all kept "
                f"(solved {sum(map(bool, solved))} of {len(solved)}); "
                f"{len(m.get('checkpoints', []))} expert checkpoints from seeds {experts}, "
                f"noise_std {m.get('noise_std')}, last run's {wall}")
    return f"manifest:  {', '.join(sorted(m))} (no episode counts recorded)"


def format_statistics(s: dict, obs_mode: str, val_fraction: float, split_seed: int) -> str:
    fmt = {"float_kind": lambda x: f"{x:.5f}"}
    lines = [f"statistics (task.obs={obs_mode}; training split of data.val_fraction={val_fraction}, "
             f"data.split_seed={split_seed}):",
             f"  split         {len(s['train'])} train / {len(s['val'])} val episodes (val {s['val']})"]
    for k in KEYS:
        arr = s["stats"][k].numpy()
        body = np.array2string(arr, max_line_width=110, formatter=fmt).replace("\n", "\n" + " " * 16)
        lines.append(f"  {k:<12}  {body}")
    lines.append(f"  stats sha256  {stats_digest(s['stats'])}")
    lines.append(f"  data sha256   {s['raw_digest']}  (all states and actions, float32)")
    seeds = [x for x in s["seeds"] if x >= 0]
    if seeds:
        lines.append(f"  data seeds    {len(seeds)} (min {min(seeds)}, max {max(seeds)})")
    return "\n".join(lines)
