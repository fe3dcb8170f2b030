"""Evaluation metrics (SPEC section 5), per episode, per (method, d, h) and per d.

* success: some step's reward reached 4 (``SUCCESS_REWARD``); the rate comes with a 95%
  Wilson score interval (well behaved at 0/n and n/n, unlike the normal approximation).
* return: the sum of the per-step rewards over the episode (ACT's and the paper's
  "average return" is its mean).
* steps to success: the number of env steps up to and including the first step with
  reward 4; the mean is over successful episodes only (None if there are none).
* smoothness, on the *commanded* actions (before any perturbation noise): the mean
  absolute change |a_t - a_{t-1}| (averaged over the action dimensions) at chunk switches
  (steps whose newest source chunk differs from the previous step's) versus within chunks,
  and the mean jerk |a_t - 3 a_{t-1} + 3 a_{t-2} - a_{t-3}| (rad per step^3).
* per d: success pooled over the valid h (equal episodes per h, so the pooled rate equals
  the mean of the per-h rates, and the Wilson interval uses all episodes); the other
  metrics are the mean of the per-h values.
"""

from __future__ import annotations

import math

import numpy as np

from remac_ft.envs.aloha import SUCCESS_REWARD

Z95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    if n <= 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (lo, hi)


def smoothness(actions: np.ndarray, chunk_ids: np.ndarray) -> dict:
    a = np.asarray(actions, dtype=np.float64)
    ids = np.asarray(chunk_ids)
    out = {"switch_change": None, "within_change": None, "jerk": None}
    if len(a) >= 2:
        change = np.abs(np.diff(a, axis=0)).mean(-1)
        switch = ids[1:] != ids[:-1]
        if switch.any():
            out["switch_change"] = float(change[switch].mean())
        if (~switch).any():
            out["within_change"] = float(change[~switch].mean())
    if len(a) >= 4:
        jerk = a[3:] - 3 * a[2:-1] + 3 * a[1:-2] - a[:-3]
        out["jerk"] = float(np.abs(jerk).mean())
    return out


def episode_metrics(log) -> dict:
    """One ``EpisodeLog`` -> a JSON-ready dict (also what ``episodes.jsonl`` stores)."""
    rewards = np.asarray(log.rewards, dtype=np.float64)
    hit = np.flatnonzero(rewards >= SUCCESS_REWARD)
    success = bool(log.success or len(hit))
    queries = np.asarray(log.queries, dtype=np.int64).reshape(-1, 3)
    return {
        "seed": int(log.seed),
        "success": success,
        "return": float(rewards.sum()),
        "steps_to_success": int(hit[0]) + 1 if len(hit) else None,
        "steps": int(len(rewards)),
        **smoothness(np.asarray(log.actions), np.asarray(log.chunk_ids)),
        # per query after the first: true delay and the estimate given to the policy
        "delays_true": queries[1:, 1].tolist(),
        "delays_est": queries[1:, 2].tolist(),
        "displacement": log.displacement,
        # delay_model=replay: ticks the chunk had run out, queries whose delay beat the estimator
        "starved": int(getattr(log, "starved", 0)),
        "underestimates": int(getattr(log, "underestimates", 0)),
        # A2C2: steps whose correction was non-finite and the planned action ran instead
        "correct_fallbacks": int(getattr(log, "correct_fallbacks", 0)),
    }


def _mean(values) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def aggregate(episodes: list[dict]) -> dict:
    """Per-cell summary of ``episode_metrics`` dicts."""
    n = len(episodes)
    k = sum(e["success"] for e in episodes)
    true = [d for e in episodes for d in e["delays_true"]]
    est = [d for e in episodes for d in e["delays_est"]]
    return {
        "episodes": n,
        "successes": int(k),
        "success_rate": k / n if n else None,
        "success_ci": list(wilson_interval(k, n)),
        "mean_return": _mean(e["return"] for e in episodes),
        "steps_to_success": _mean(e["steps_to_success"] for e in episodes),
        "switch_change": _mean(e["switch_change"] for e in episodes),
        "within_change": _mean(e["within_change"] for e in episodes),
        "jerk": _mean(e["jerk"] for e in episodes),
        "mean_true_delay": _mean(true),
        "mean_est_delay": _mean(est),
        "starved": int(sum(e.get("starved", 0) for e in episodes)),
        "underestimates": int(sum(e.get("underestimates", 0) for e in episodes)),
        "correct_fallbacks": int(sum(e.get("correct_fallbacks", 0) for e in episodes)),
        "queries": len(true),
    }


def _cell_successes(c: dict) -> int:
    """A cell's success count: an ``aggregate`` dict's ``successes``, or, for a row of a
    results file (``success`` rate and ``episodes``), round(success * episodes)."""
    if "successes" in c:
        return int(c["successes"])
    if c.get("h") == "mean":
        raise ValueError("mean_over_horizons got a results row with h = 'mean' (already pooled over h); "
                         "pass the per-h rows only")
    if "success" in c and "episodes" in c:
        return round(c["success"] * c["episodes"])
    raise ValueError(f"mean_over_horizons needs cells with 'successes' and 'episodes' (aggregate() dicts) or "
                     f"'success' and 'episodes' (results-file rows); this one has {sorted(c)}")


def mean_over_horizons(cells: list[dict]) -> dict:
    """Per-d summary of per-(d, h) cells: ``aggregate`` dicts or rows of a results file
    (see the module docstring); a metric a cell lacks counts as missing."""
    k = sum(_cell_successes(c) for c in cells)
    n = sum(c["episodes"] for c in cells)
    out = {"episodes": n, "successes": k, "success_rate": k / n if n else None,
           "success_ci": list(wilson_interval(k, n))}
    for key in ("mean_return", "steps_to_success", "switch_change", "within_change", "jerk",
                "mean_true_delay", "mean_est_delay"):
        out[key] = _mean(c.get(key) for c in cells)
    return out


def per_delay(cells: list[dict], methods, delays, mean=mean_over_horizons) -> list[dict]:
    """One summary per (method, d) that has cells: ``mean`` over its h (the harness's pooling
    by default; the offline score passes its own)."""
    out = []
    for m in methods:
        for d in delays:
            group = [c for c in cells if c["method"] == m and c["delay"] == d]
            if group:
                out.append({"method": m, "delay": d, "horizons": [c["horizon"] for c in group], **mean(group)})
    return out
