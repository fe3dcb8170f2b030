"""Per-episode and dataset statistics in LeRobot's ``stats.json`` / ``stats/<feature>/<stat>`` form.

Numeric features: min, max, mean, std, count and the quantiles LeRobot records
(q01 ... q99), per dimension. Camera features: per-channel values of frames scaled to
[0, 1], shaped (3, 1, 1) as in LeRobot, over a sample of each episode's frames. The
dataset statistics of a numeric feature are exact over all frames; those of a camera are
the count-weighted combination of the episodes' (pooled variance, averaged quantiles),
which is also how LeRobot aggregates.
"""

from __future__ import annotations

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QKEYS = tuple(f"q{int(round(q * 100)):02d}" for q in QUANTILES)


def array_stats(x: np.ndarray) -> dict[str, np.ndarray]:
    """Statistics over axis 0 of (N, D) values."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    out = {"min": x.min(0), "max": x.max(0), "mean": x.mean(0), "std": x.std(0),
           "count": np.array([len(x)], dtype=np.int64)}
    for k, q in zip(QKEYS, np.quantile(x, QUANTILES, axis=0)):
        out[k] = q
    return out


def image_stats(frames: np.ndarray, max_frames: int = 100) -> dict[str, np.ndarray]:
    """Per-channel statistics of (T, H, W, 3) uint8 frames as (3, 1, 1) arrays in [0, 1]."""
    step = max(1, len(frames) // max_frames)
    px = frames[::step].reshape(-1, frames.shape[-1]).astype(np.float64) / 255.0
    s = array_stats(px)
    return {k: (v if k == "count" else v.reshape(-1, 1, 1)) for k, v in s.items()} | {
        "count": np.array([len(frames)], dtype=np.int64)}


def aggregate(per_episode: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Count-weighted combination of episode statistics."""
    n = np.array([float(s["count"][0]) for s in per_episode])
    w = n / n.sum()
    shape = per_episode[0]["mean"].shape
    mean = sum(wi * s["mean"] for wi, s in zip(w, per_episode))
    var = sum(wi * (s["std"] ** 2 + (s["mean"] - mean) ** 2) for wi, s in zip(w, per_episode))
    out = {"min": np.min([s["min"] for s in per_episode], axis=0), "max": np.max([s["max"] for s in per_episode], axis=0),
           "mean": mean.reshape(shape), "std": np.sqrt(var).reshape(shape),
           "count": np.array([int(n.sum())], dtype=np.int64)}
    for k in QKEYS:
        out[k] = sum(wi * s[k] for wi, s in zip(w, per_episode)).reshape(shape)
    return out


def to_json(stats: dict[str, dict[str, np.ndarray]]) -> dict:
    return {f: {k: np.asarray(v).tolist() for k, v in s.items()} for f, s in stats.items()}
