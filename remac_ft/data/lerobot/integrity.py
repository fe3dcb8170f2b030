"""What a v3 dataset must satisfy before anything trains on it, beyond being readable.

A parquet file whose pages hold garbage but whose footer is intact reads without an error,
a list column may hold rows of the wrong length, ``meta/episodes`` may disagree with the
frames and a declared camera's video may be absent: LeRobot itself would fail or mis-index
on each, and a policy trained on them learns from shifted or absurd values. So every read
checks, and each failure is a ``DatasetError`` naming the file, episode and frame:

* **row lengths**: every row of a vector column has the length the feature declares
  (``info.json`` ``shape``), row by row, not just on average;
* **values**: finite, and within the feature's recorded range -- ``meta/stats.json``'s
  ``min`` / ``max`` (exact over all frames, as LeRobot's ``compute_stats`` writes them)
  widened by ``BOUND_MARGIN`` of the range on each side. Without a ``stats.json`` entry
  the range is the data's own 1st..99th percentile widened by ``FALLBACK_MARGIN`` ranges,
  which garbage bytes (|x| up to 1e38) still exceed while real trajectories do not;
* **indices**: ``dataset_from_index`` / ``dataset_to_index`` span ``length`` frames and
  equal the ``index`` column of those frames;
* **videos**: every ``dtype: video`` feature of ``info.json`` has its mp4 for every
  episode, whether or not the recipe reads cameras.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from remac_ft.data.episodes import DatasetError
from remac_ft.data.lerobot import layout as L

BOUND_MARGIN = 0.05  # of (max - min), each side, around meta/stats.json's range
FALLBACK_MARGIN = 10.0  # of (q99 - q01), each side, when stats.json has no entry
ABS_SLACK = 1e-5  # float32 storage of float64 statistics


def read_stats(root: Path) -> dict:
    """meta/stats.json (feature -> stat -> values), or {} when the dataset has none."""
    path = Path(root) / L.STATS_PATH
    if not path.is_file():
        return {}
    try:
        stats = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path}: corrupt JSON ({e}); re-export or re-download the dataset") from e
    if not isinstance(stats, dict):
        raise DatasetError(f"{path}: expected a JSON object of feature statistics")
    return stats


def check_row_lengths(col, path: Path, key: str, want: int | None) -> None:
    """Every row of the list column ``col`` holds ``want`` values (None: all rows alike)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    vals = col.combine_chunks() if hasattr(col, "combine_chunks") else col
    if not (pa.types.is_list(vals.type) or pa.types.is_large_list(vals.type)
            or pa.types.is_fixed_size_list(vals.type)):
        return
    if vals.null_count:
        row = int(np.flatnonzero(vals.is_null().to_numpy(zero_copy_only=False))[0])
        raise DatasetError(f"{path}: column {key!r} row {row} is null; every frame needs a value")
    lens = pc.list_value_length(vals).to_numpy(zero_copy_only=False)
    ref = int(want) if want is not None else (int(lens[0]) if len(lens) else 0)
    bad = np.flatnonzero(lens != ref)
    if len(bad):
        r = int(bad[0])
        raise DatasetError(
            f"{path}: column {key!r} row {r} holds {int(lens[r])} values where the feature has {ref} "
            f"({len(bad)} rows of the wrong length); ragged rows would shift values between frames: "
            f"the data file is corrupt, re-export or re-download it")


def _range(stats: dict, key: str, dim: int) -> tuple[np.ndarray, np.ndarray, str] | None:
    s = stats.get(key)
    if not isinstance(s, dict) or "min" not in s or "max" not in s:
        return None
    try:
        lo = np.asarray(s["min"], dtype=np.float64).reshape(-1)
        hi = np.asarray(s["max"], dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return None
    if lo.shape != (dim,) or hi.shape != (dim,):
        return None
    return lo, hi, "meta/stats.json's min/max"


def value_bounds(stats: dict, key: str, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
    """(low, high, where from) per dimension of the (N, D) finite values of ``key``."""
    rec = _range(stats, key, x.shape[1])
    if rec is not None:
        lo, hi, src = rec
        span = hi - lo
        pad = BOUND_MARGIN * span + ABS_SLACK * np.maximum(1.0, np.maximum(np.abs(lo), np.abs(hi)))
        return lo - pad, hi + pad, f"{src} widened by {BOUND_MARGIN:g} of the range"
    q01, q99 = np.quantile(x, [0.01, 0.99], axis=0)
    pad = FALLBACK_MARGIN * (q99 - q01) + 1e-3 * np.maximum(1.0, np.maximum(np.abs(q01), np.abs(q99)))
    return q01 - pad, q99 + pad, f"the data's 1st-99th percentile widened by {FALLBACK_MARGIN:g} ranges (no stats.json entry)"


def check_values(root: Path, key: str, per_episode: list[tuple[int, np.ndarray]], stats: dict) -> None:
    """Finite values within ``value_bounds``; ``per_episode`` is (episode index, (T, D) values)."""
    for e, x in per_episode:
        bad = ~np.isfinite(x)
        if bad.any():
            f, j = (int(v) for v in np.argwhere(bad)[0])
            raise DatasetError(f"{root}: {key} of episode {e}, frame {f}, dimension {j} is {x[f, j]} "
                               f"({int(bad.any(1).sum())} frames of that episode are not finite); "
                               f"the data file is corrupt: re-export or re-download it")
    allx = np.concatenate([x for _, x in per_episode]).astype(np.float64)
    if not len(allx):
        return
    lo, hi, src = value_bounds(stats, key, allx)
    for e, x in per_episode:
        out = (x < lo) | (x > hi)
        if out.any():
            f, j = (int(v) for v in np.argwhere(out)[0])
            raise DatasetError(
                f"{root}: {key} of episode {e}, frame {f}, dimension {j} is {float(x[f, j]):.6g}, outside "
                f"[{lo[j]:.6g}, {hi[j]:.6g}] ({src}; {int(out.any(1).sum())} frames of that episode "
                f"outside); the data file is corrupt (re-export or re-download it), or meta/stats.json "
                f"is stale (recompute it from the data)")


def check_index_range(path: Path, e: int, length: int, meta: dict, k: int, index: np.ndarray | None) -> None:
    """``dataset_from_index`` / ``dataset_to_index`` of episode row ``k`` against its frames."""
    if "dataset_from_index" not in meta or "dataset_to_index" not in meta:
        return
    lo, hi = meta["dataset_from_index"][k], meta["dataset_to_index"][k]
    if lo is None or hi is None:
        raise DatasetError(f"{path}: episode {e} has no dataset_from_index / dataset_to_index in meta/episodes")
    lo, hi = int(lo), int(hi)
    if hi - lo != length:
        raise DatasetError(
            f"{path}: episode {e}: meta/episodes says dataset_from_index {lo}, dataset_to_index {hi} "
            f"({hi - lo} frames) but length {length}; the metadata is inconsistent (re-export the dataset)")
    if index is not None and length and not np.array_equal(index, np.arange(lo, hi)):
        raise DatasetError(
            f"{path}: episode {e}: its frames carry index {int(index[0])}..{int(index[-1])} but meta/episodes "
            f"says dataset_from_index {lo}, dataset_to_index {hi}; LeRobot would load other frames for "
            f"this episode: the metadata or the data file is inconsistent (re-export the dataset)")


def video_features(info: dict) -> list[str]:
    return [k for k, f in info["features"].items() if isinstance(f, dict) and f.get("dtype") == "video"]


def check_videos(root: Path, info: dict, meta: dict) -> None:
    """Every declared video feature has its mp4 for every episode (cameras read or not)."""
    tpl = info.get("video_path") or L.VIDEO_PATH
    for key in video_features(info):
        cols = [f"videos/{key}/{c}" for c in ("chunk_index", "file_index")]
        missing = [c for c in cols if c not in meta]
        if missing:
            raise DatasetError(f"{root}: meta/info.json declares the video feature {key!r} but meta/episodes has "
                               f"no {missing[0]!r} column; the dataset is incomplete (re-export it, or remove "
                               f"the feature from meta/info.json if it has no such camera)")
        seen = set()
        for k, e in enumerate(meta["episode_index"]):
            c, f = meta[cols[0]][k], meta[cols[1]][k]
            if c is None or f is None:
                raise DatasetError(f"{root}: episode {e} has no {key} video entry in meta/episodes")
            if (c, f) in seen:
                continue
            seen.add((c, f))
            path = root / tpl.format(video_key=key, chunk_index=int(c), file_index=int(f))
            if not path.is_file():
                raise DatasetError(
                    f"{path}: missing video of the declared camera {key!r} (episode {e} refers to it); "
                    f"the dataset is incomplete: restore the file, or remove the feature from "
                    f"meta/info.json if the dataset has no such camera")


def check_fps(root: Path, fps: float, task: str, task_fps: float | None) -> None:
    """A simulated task runs at its own rate; a dataset at another rate would time its chunks wrong."""
    if task_fps is None or abs(float(fps) - float(task_fps)) < 1e-6:
        return
    raise DatasetError(
        f"{root}: the dataset is recorded at {float(fps):g} fps but task {task} runs at {float(task_fps):g} Hz, "
        f"so a chunk of P actions would span another duration; resample the dataset to "
        f"{float(task_fps):g} fps, or train with task.name=dataset (recipe *_dataset), which adopts the "
        f"dataset's fps")
