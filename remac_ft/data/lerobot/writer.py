"""``remac-ft data export format=lerobot``: ALOHA HDF5 episodes -> a LeRobotDataset v3 directory.

Everything goes into ``.<out>.tmp-<pid>`` beside the destination, which is renamed into
place only once the last file is closed, so an interrupted export leaves no dataset that
looks complete. One data file, one episodes file and one video per camera hold all
episodes (v3 concatenates episodes; LeRobot starts a new file past 100 MB of parquet or
200 MB of video, which 50 ALOHA episodes are far below, so a larger export is refused
rather than written in a way LeRobot would not).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from remac_ft.data.episodes import DatasetError, Episode, episode_files, read_episode
from remac_ft.data.lerobot import layout as L
from remac_ft.data.lerobot.stats import aggregate, array_stats, image_stats, to_json
from remac_ft.data.lerobot.video import DEFAULT_CODEC, DEFAULT_CRF, encode_video


def _pa():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as e:  # pragma: no cover - pyarrow is a pinned dependency
        raise DatasetError("LeRobot datasets need pyarrow: pip install -e '.[lerobot]'") from e
    return pa, pq


def _vector(pa, x: np.ndarray):
    """(N, D) float32 -> fixed_size_list<float32>[D], what HF datasets writes for shape (D,)."""
    x = np.ascontiguousarray(x, dtype=np.float32)
    return pa.FixedSizeListArray.from_arrays(pa.array(x.reshape(-1), pa.float32()), x.shape[1])


def _write_parquet(pq, table, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path, compression="snappy")


def _tasks_table(pa, tasks: list[str]):
    """meta/tasks.parquet as pandas writes it: index ``task`` (the text), column ``task_index``."""
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
             "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    schema = pa.schema([("task_index", pa.int64()), ("task", pa.string())],
                       metadata={b"pandas": json.dumps(pandas_meta).encode()})
    return pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())},
                    schema=schema)


def _check(eps: list[Episode], files: list[Path]) -> None:
    ref, ref_f = eps[0], files[0]
    for ep, f in zip(eps, files):
        if ep.action.ndim != 2 or ep.action.shape[1] != 14 or ep.qpos.shape[1:] != (14,):
            raise DatasetError(f"{f}: action {ep.action.shape} / qpos {ep.qpos.shape}; an ALOHA episode has 14-D both")
        if (ep.env_state is None) != (ref.env_state is None) or (
                ep.env_state is not None and ep.env_state.shape[1] != ref.env_state.shape[1]):
            raise DatasetError(f"{f}: its env_state differs from {ref_f.name}'s; episodes of different tasks are mixed")
        if sorted(ep.images) != sorted(ref.images) or any(ep.images[c].shape[1:] != ref.images[c].shape[1:]
                                                          for c in ep.images):
            raise DatasetError(f"{f}: cameras or image sizes differ from {ref_f.name}'s")
        if (ep.reward is None) != (ref.reward is None):
            raise DatasetError(f"{f}: has {'no ' if ep.reward is None else ''}reward unlike {ref_f.name}")


def _fps(eps: list[Episode], fps: int | None) -> int:
    dts = {round(float(ep.attrs["dt"]), 9) for ep in eps if "dt" in ep.attrs}
    if len(dts) > 1:
        raise DatasetError(f"episodes were recorded at different time steps {sorted(dts)}; export them separately")
    rec = round(1.0 / dts.pop()) if dts else None
    if fps is None:
        if rec is None:
            raise DatasetError("the episodes carry no dt attribute: give the recording rate, e.g. fps=50")
        return int(rec)
    if rec is not None and int(fps) != rec:
        raise DatasetError(f"fps={fps} contradicts the episodes' dt ({1.0 / rec:g} s = {rec} fps); "
                           f"leave fps= out or set fps={rec}")
    if int(fps) <= 0:
        raise DatasetError(f"fps must be a positive integer, got {fps}")
    return int(fps)


def _task(eps: list[Episode]) -> str:
    names = {str(ep.attrs.get("task", "")) for ep in eps}
    if len(names) > 1:
        raise DatasetError(f"episodes of several tasks {sorted(names)}; export each task on its own")
    name = names.pop()
    if not name:  # ACT's own recordings: infer from the object pose size
        n = eps[0].env_state.shape[1] if eps[0].env_state is not None else None
        name = {7: "transfer_cube", 14: "insertion"}.get(n, "")
    return L.TASK_TEXT.get(name, name or "aloha")


def features_of(ep: Episode, task_text: str, video_infos: dict[str, dict]) -> dict:
    feats: dict[str, dict] = {}
    for field, key in L.FEATURES.items():
        arr = ep.action if field == "action" else getattr(ep, field)
        if arr is None:
            continue
        if field == "reward":
            feats[key] = {"dtype": "float32", "shape": [1], "names": None}
            continue
        if field == "env_state":
            names = L.ENV_STATE_NAMES.get(L.task_name(task_text) or "", None)
            names = names if names and len(names) == arr.shape[1] else [f"env_{i}" for i in range(arr.shape[1])]
        else:
            names = list(L.MOTORS)
        feats[key] = {"dtype": "float32", "shape": [int(arr.shape[1])], "names": names}
    for cam, arr in ep.images.items():
        h, w = arr.shape[1:3]
        feats[L.IMAGE_PREFIX + cam] = {"dtype": "video", "shape": [int(h), int(w), 3],
                                       "names": ["height", "width", "channels"], "info": video_infos[cam]}
    for key, dtype in L.INDEX_FEATURES.items():
        feats[key] = {"dtype": dtype, "shape": [1], "names": None}
    return feats


def export_lerobot(src: str | Path, out: str | Path, fps: int | None = None, codec: str = DEFAULT_CODEC,
                   crf: int = DEFAULT_CRF, robot_type: str = "aloha") -> dict:
    """Write the HDF5 episodes of ``src`` as a v3 dataset at ``out``; returns its info.json."""
    pa, pq = _pa()
    src, out = Path(src), Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DatasetError(f"{out} already exists; remove it or choose another out=")
    files = episode_files(src)
    eps = [read_episode(f) for f in files]
    _check(eps, files)
    fps = _fps(eps, fps)
    task_text = _task(eps)
    cams = list(eps[0].images)

    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        lengths = [len(ep) for ep in eps]
        starts = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        # videos: one file per camera, the episodes one after another
        video_infos = {}
        for cam in cams:
            vpath = tmp / L.VIDEO_PATH.format(video_key=L.IMAGE_PREFIX + cam, chunk_index=0, file_index=0)
            vpath.parent.mkdir(parents=True, exist_ok=True)
            video_infos[cam] = encode_video(vpath, (img for ep in eps for img in ep.images[cam]), fps, codec, crf)
            if vpath.stat().st_size > L.VIDEO_FILES_SIZE_IN_MB * 2**20:
                raise DatasetError(f"the {cam} video exceeds {L.VIDEO_FILES_SIZE_IN_MB} MB; export fewer episodes")
        feats = features_of(eps[0], task_text, video_infos)

        # data/chunk-000/file-000.parquet: one row per frame
        cols = {}
        for field, key in L.FEATURES.items():
            if key not in feats:
                continue
            arr = np.concatenate([ep.action if field == "action" else getattr(ep, field) for ep in eps])
            cols[key] = pa.array(arr.astype(np.float32), pa.float32()) if field == "reward" else _vector(pa, arr)
        frame_index = np.concatenate([np.arange(n) for n in lengths]).astype(np.int64)
        cols["timestamp"] = pa.array((frame_index / fps).astype(np.float32), pa.float32())
        cols["frame_index"] = pa.array(frame_index, pa.int64())
        cols["episode_index"] = pa.array(np.repeat(np.arange(len(eps)), lengths).astype(np.int64), pa.int64())
        cols["index"] = pa.array(np.arange(int(starts[-1]), dtype=np.int64), pa.int64())
        cols["task_index"] = pa.array(np.zeros(int(starts[-1]), np.int64), pa.int64())
        data_path = tmp / L.DATA_PATH.format(chunk_index=0, file_index=0)
        _write_parquet(pq, pa.table(cols), data_path)
        if data_path.stat().st_size > L.DATA_FILES_SIZE_IN_MB * 2**20:
            raise DatasetError(f"the data table exceeds {L.DATA_FILES_SIZE_IN_MB} MB; export fewer episodes")

        # statistics per episode and for the dataset
        ep_stats = []
        for i, ep in enumerate(eps):
            s = {}
            for field, key in L.FEATURES.items():
                if key in feats:
                    s[key] = array_stats(ep.action if field == "action" else getattr(ep, field))
            for cam in cams:
                s[L.IMAGE_PREFIX + cam] = image_stats(ep.images[cam])
            fi = np.arange(lengths[i])
            s["timestamp"] = array_stats(fi / fps)
            s["frame_index"] = array_stats(fi)
            s["episode_index"] = array_stats(np.full(lengths[i], i))
            s["index"] = array_stats(np.arange(starts[i], starts[i + 1]))
            s["task_index"] = array_stats(np.zeros(lengths[i]))
            ep_stats.append(s)
        stats = {}
        for key in ep_stats[0]:
            field = next((f for f, k in L.FEATURES.items() if k == key), None)
            if field is not None:  # numeric features: exact over all frames
                stats[key] = array_stats(np.concatenate([ep.action if field == "action" else getattr(ep, field)
                                                         for ep in eps]))
            else:
                stats[key] = aggregate([s[key] for s in ep_stats])

        # meta/episodes/chunk-000/file-000.parquet: one row per episode
        ecols: dict = {
            "episode_index": pa.array(range(len(eps)), pa.int64()),
            "tasks": pa.array([[task_text]] * len(eps), pa.list_(pa.string())),
            "length": pa.array(lengths, pa.int64()),
            "data/chunk_index": pa.array([0] * len(eps), pa.int64()),
            "data/file_index": pa.array([0] * len(eps), pa.int64()),
            "dataset_from_index": pa.array(starts[:-1], pa.int64()),
            "dataset_to_index": pa.array(starts[1:], pa.int64()),
        }
        for cam in cams:
            k = f"videos/{L.IMAGE_PREFIX}{cam}"
            ecols[f"{k}/chunk_index"] = pa.array([0] * len(eps), pa.int64())
            ecols[f"{k}/file_index"] = pa.array([0] * len(eps), pa.int64())
            ecols[f"{k}/from_timestamp"] = pa.array(starts[:-1] / fps, pa.float64())
            ecols[f"{k}/to_timestamp"] = pa.array(starts[1:] / fps, pa.float64())
        ecols["meta/episodes/chunk_index"] = pa.array([0] * len(eps), pa.int64())
        ecols["meta/episodes/file_index"] = pa.array([0] * len(eps), pa.int64())
        for key in ep_stats[0]:
            for stat in ep_stats[0][key]:
                ecols[f"stats/{key}/{stat}"] = pa.array([np.asarray(s[key][stat]).tolist() for s in ep_stats])
        ecols["seed"] = pa.array([int(ep.attrs.get("seed", -1)) for ep in eps], pa.int64())  # remac-ft's
        _write_parquet(pq, pa.table(ecols), tmp / L.EPISODES_PATH.format(chunk_index=0, file_index=0))
        _write_parquet(pq, _tasks_table(pa, [task_text]), tmp / L.TASKS_PATH)

        info = {
            "codebase_version": L.CODEBASE_VERSION, "robot_type": robot_type,
            "total_episodes": len(eps), "total_frames": int(starts[-1]), "total_tasks": 1,
            "chunks_size": L.CHUNKS_SIZE, "data_files_size_in_mb": L.DATA_FILES_SIZE_IN_MB,
            "video_files_size_in_mb": L.VIDEO_FILES_SIZE_IN_MB, "fps": fps,
            "splits": {"train": f"0:{len(eps)}"},
            "data_path": L.DATA_PATH, "video_path": L.VIDEO_PATH if cams else None, "features": feats,
        }
        (tmp / L.STATS_PATH).write_text(json.dumps(to_json(stats), indent=2))
        (tmp / L.INFO_PATH).write_text(json.dumps(info, indent=4))  # last: it marks a complete dataset
        if out.exists():
            out.rmdir()  # empty (checked above)
        out.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return info
