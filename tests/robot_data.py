"""A LeRobot v3 dataset of a made-up robot, written by hand from LeRobot's layout (not by
remac-ft's exporter): the tests of task.name=dataset and of the refusals read it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from remac_ft.data.lerobot.stats import array_stats, to_json


def arm_episodes(n_episodes: int = 6, length: int = 48, dof: int = 6, seed: int = 0) -> list[dict]:
    """Smooth joint trajectories of a single arm: state = joint positions, action = the next ones."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_episodes):
        t = np.arange(length + 1)[:, None] / 10.0
        phase, amp = rng.uniform(0, 2 * np.pi, dof), rng.uniform(0.3, 1.0, dof)
        q = (amp * np.sin(t + phase) + 0.1 * np.arange(dof)).astype(np.float32)
        out.append({"observation.state": q[:-1], "actions": q[1:]})
    return out


def write_v3(root: Path, episodes: list[dict], fps: int = 30, per_file: int = 3, videos: tuple[str, ...] = (),
             compression: str = "snappy", robot_type: str = "so100") -> Path:
    """Episodes (feature -> (T, D) array) as a v3 dataset, ``per_file`` episodes to a data file."""
    root = Path(root)
    keys = list(episodes[0])
    lengths = [len(next(iter(e.values()))) for e in episodes]
    starts = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    file_of = [i // per_file for i in range(len(episodes))]
    for f in sorted(set(file_of)):
        idx = [i for i in range(len(episodes)) if file_of[i] == f]
        cols = {}
        for k in keys:
            x = np.concatenate([episodes[i][k] for i in idx]).astype(np.float32)
            cols[k] = pa.FixedSizeListArray.from_arrays(pa.array(x.reshape(-1), pa.float32()), x.shape[1])
        fi = np.concatenate([np.arange(lengths[i]) for i in idx])
        cols["timestamp"] = pa.array((fi / fps).astype(np.float32))
        cols["frame_index"] = pa.array(fi.astype(np.int64))
        cols["episode_index"] = pa.array(np.repeat(idx, [lengths[i] for i in idx]).astype(np.int64))
        cols["index"] = pa.array(np.concatenate([np.arange(starts[i], starts[i + 1]) for i in idx]))
        cols["task_index"] = pa.array(np.zeros(len(fi), np.int64))
        path = root / f"data/chunk-000/file-{f:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(cols), path, compression=compression, use_dictionary=False)
    n = len(episodes)
    meta = {"episode_index": pa.array(range(n), pa.int64()), "tasks": [["move the arm"]] * n,
            "length": pa.array(lengths, pa.int64()), "data/chunk_index": [0] * n, "data/file_index": file_of,
            "dataset_from_index": starts[:-1], "dataset_to_index": starts[1:]}
    for v in videos:
        meta[f"videos/{v}/chunk_index"] = [0] * n
        meta[f"videos/{v}/file_index"] = [0] * n
        meta[f"videos/{v}/from_timestamp"] = starts[:-1] / fps
        meta[f"videos/{v}/to_timestamp"] = starts[1:] / fps
    path = root / "meta/episodes/chunk-000/file-000.parquet"
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(meta), path)
    stats = {k: array_stats(np.concatenate([e[k] for e in episodes])) for k in keys}
    (root / "meta/stats.json").write_text(json.dumps(to_json(stats)))
    feats = {k: {"dtype": "float32", "shape": [int(episodes[0][k].shape[1])],
                 "names": [f"joint_{j}" for j in range(episodes[0][k].shape[1])]} for k in keys}
    for v in videos:
        feats[v] = {"dtype": "video", "shape": [32, 48, 3], "names": ["height", "width", "channels"]}
    for k, dt in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                  ("index", "int64"), ("task_index", "int64")):
        feats[k] = {"dtype": dt, "shape": [1], "names": None}
    info = {"codebase_version": "v3.0", "robot_type": robot_type, "total_episodes": n,
            "total_frames": int(starts[-1]), "total_tasks": 1, "chunks_size": 1000, "fps": fps,
            "splits": {"train": f"0:{n}"}, "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4" if videos else None,
            "features": feats}
    (root / "meta/info.json").write_text(json.dumps(info, indent=2))
    return root
