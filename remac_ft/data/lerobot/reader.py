"""Read a local LeRobotDataset v3 into remac-ft ``Episode`` objects (no hub, no network).

Episodes come from ``meta/episodes``; their frames are the rows of the data files with
that ``episode_index``, ordered by ``frame_index``; camera frames are decoded from the mp4
at ``from_timestamp + frame_index / fps`` and resized to the recipe's image size. The
features map back as in ``layout.FEATURES``. Whatever the recipe's state layout needs and
the dataset lacks or shapes differently is a ``DatasetError`` that names both sides;
so is a missing, truncated or inconsistent file.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from remac_ft.data.episodes import DatasetError, Episode
from remac_ft.data.lerobot import layout as L
from remac_ft.data.lerobot.integrity import (
    check_fps,
    check_index_range,
    check_row_lengths,
    check_values,
    check_videos,
    read_stats,
)
from remac_ft.data.lerobot.video import VideoError, decode_frames
from remac_ft.envs.layouts import STATE_LAYOUTS

ACTION_DIM = 14
QPOS_DIM = 14


def _pq():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as e:  # pragma: no cover - pyarrow is a pinned dependency
        raise DatasetError("LeRobot datasets need pyarrow: pip install -e '.[lerobot]'") from e
    return pa, pq


def read_info(root: str | Path) -> dict:
    """meta/info.json, checked: a v3 dataset with fps and features."""
    root = Path(root)
    path = root / L.INFO_PATH
    if not root.is_dir():
        raise DatasetError(f"LeRobot dataset {root} does not exist; export one with "
                           f"`remac-ft data export format=lerobot path=HDF5_DIR out={root}`")
    if not path.is_file():
        raise DatasetError(f"{root} is not a LeRobotDataset: {L.INFO_PATH} is missing (an incomplete copy or "
                           f"download?); a v3 dataset has meta/info.json, meta/episodes/, data/ and videos/")
    try:
        info = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path}: corrupt JSON ({e}); re-export or re-download the dataset") from e
    if not isinstance(info, dict):
        raise DatasetError(f"{path}: expected a JSON object")
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        hint = (" convert it with LeRobot's `python -m lerobot.scripts.convert_dataset_v21_to_v30`"
                if version.startswith("v2") else "")
        raise DatasetError(f"{path}: codebase_version {version or 'missing'}; remac-ft reads LeRobotDataset v3.x.{hint}")
    for key in ("fps", "features"):
        if key not in info:
            raise DatasetError(f"{path}: no {key!r} entry; the file is incomplete")
    if not isinstance(info["features"], dict) or not isinstance(info["fps"], (int, float)) or info["fps"] <= 0:
        raise DatasetError(f"{path}: 'features' must be a mapping and 'fps' a positive number")
    return info


def _shape(info: dict, key: str) -> tuple[int, ...]:
    return tuple(int(s) for s in info["features"][key].get("shape", ()))


def check_layout(info: dict, root: Path, obs_mode: str, cameras: tuple[str, ...], task: str | None,
                 features: dict[str, str] | None = None) -> None:
    """The recipe's state layout and cameras against the dataset's features."""
    feats = info["features"]
    fmap = features or L.FEATURES
    layout = STATE_LAYOUTS[obs_mode]
    env_dim = len(L.ENV_STATE_NAMES[task]) if task in L.ENV_STATE_NAMES else None
    want = {"action": ACTION_DIM, "qpos": QPOS_DIM, "qvel": QPOS_DIM, "env_state": env_dim}
    sizes = " + ".join(f"{k} {want[k] or '?'}" for k in layout)
    need = ["action", *layout]
    for field in need:
        key = fmap[field]
        if key not in feats:
            have = ", ".join(k for k in feats if k not in L.INDEX_FEATURES)
            hint = (" (set task.obs=state_noqvel, which has no velocities)" if field == "qvel"
                    and L.FEATURES["env_state"] in feats else
                    " (set task.obs=qpos: joint positions only, LeRobot's ALOHA-sim layout)"
                    if field in ("qvel", "env_state") and fmap["qpos"] in feats else "")
            raise DatasetError(f"{root}: the recipe's task.obs={obs_mode} state ({sizes}) needs the feature {key!r} "
                               f"({field}); this dataset has {have}{hint}")
        shape = _shape(info, key)
        if want[field] is not None and shape != (want[field],):
            raise DatasetError(
                f"{root}: feature {key!r} has shape {list(shape)}, but the recipe's task {task} with "
                f"task.obs={obs_mode} (state {sizes}) needs [{want[field]}]; the dataset is of another "
                f"robot or task -- pick the recipe of its task or a dataset of this one")
    for cam in cameras:
        key = L.IMAGE_PREFIX + cam
        if key not in feats:
            have = [k[len(L.IMAGE_PREFIX):] for k in feats if k.startswith(L.IMAGE_PREFIX)]
            raise DatasetError(f"{root}: camera {cam!r} ({key}) is not in this dataset; it has cameras {have or 'none'}"
                               f" (set task.cameras=...)")
        if feats[key].get("dtype") != "video":
            raise DatasetError(f"{root}: {key} is stored as dtype {feats[key].get('dtype')!r}; remac-ft decodes "
                               f"cameras stored as video (mp4) only")


def _read_table(pq, path: Path, columns: list[str] | None = None):
    try:
        return pq.read_table(path, columns=columns)
    except (OSError, ValueError, KeyError) as e:  # ArrowInvalid is a ValueError; missing columns a KeyError
        raise DatasetError(f"{path}: unreadable parquet file or missing columns ({e}); the dataset is corrupt "
                           f"or incomplete: re-export or re-download it") from e


def read_episode_table(root: Path) -> dict[str, np.ndarray | list]:
    """meta/episodes/*/*.parquet as columns (stats columns left out), in episode order."""
    pa, pq = _pq()
    files = sorted((root / L.EPISODES_DIR).glob("*/*.parquet"))
    if not files:
        raise DatasetError(f"{root}: no {L.EPISODES_DIR}/chunk-*/file-*.parquet; the dataset is incomplete")
    tables = []
    for f in files:
        schema = _read_schema(pq, f)
        cols = [c for c in schema.names if not c.startswith("stats/")]
        tables.append(_read_table(pq, f, cols))
    try:
        t = pa.concat_tables(tables, promote_options="default")
    except (ValueError, TypeError) as e:
        raise DatasetError(f"{root}: episode files with different columns ({e})") from e
    for c in ("episode_index", "length", "data/chunk_index", "data/file_index"):
        if c not in t.column_names:
            raise DatasetError(f"{files[0]}: no {c!r} column; not a v3 episodes table")
    cols = {c: t.column(c).to_pylist() for c in t.column_names}
    order = np.argsort(cols["episode_index"], kind="stable")
    return {c: [v[i] for i in order] for c, v in cols.items()}


def _read_schema(pq, path: Path):
    try:
        return pq.read_schema(path)
    except (OSError, ValueError) as e:
        raise DatasetError(f"{path}: unreadable parquet file ({e}); the dataset is corrupt or incomplete: "
                           f"re-export or re-download it") from e


def _vectors(col, path: Path, key: str, want: int | None = None) -> np.ndarray:
    """A list/fixed-size-list column as an (N, D) float32 array, every row checked to hold D values."""
    check_row_lengths(col, path, key, want)
    vals = col.combine_chunks() if hasattr(col, "combine_chunks") else col
    try:
        flat = np.asarray(vals.flatten().to_numpy(zero_copy_only=False), dtype=np.float32)
    except (AttributeError, TypeError, ValueError):
        flat = np.asarray(vals.to_numpy(zero_copy_only=False), dtype=np.float32)
        return flat.reshape(len(vals), -1)
    n = len(vals)
    if n == 0 or flat.size % n:
        raise DatasetError(f"{path}: column {key!r} has rows of different lengths")
    return flat.reshape(n, flat.size // n)


def _feature_size(info: dict, key: str) -> int | None:
    shape = _shape(info, key)
    return int(np.prod(shape)) if shape else None


def read_frames(root: str | Path, keys: list[str], cameras: tuple[str, ...] = (), image_size=None,
                load_images: bool = True, info: dict | None = None):
    """The frames of every episode of a v3 dataset, checked (``integrity``).

    Returns (info, meta, arrays, images): ``meta`` the episodes table (columns, episode
    order), ``arrays[k][key]`` the (T, D) values of feature ``key`` for episode row ``k``,
    ``images[k][cam]`` its (T, H, W, 3) frames of ``observation.images.<cam>``."""
    pa, pq = _pq()
    root = Path(root)
    keys = list(dict.fromkeys(keys))  # a feature named twice (state and action) is read once
    info = read_info(root) if info is None else info
    fps = float(info["fps"])
    feats = info["features"]
    for key in keys:
        if key not in feats:
            have = ", ".join(k for k in feats if k not in L.INDEX_FEATURES)
            raise DatasetError(f"{root}: no feature {key!r} in meta/info.json; it has {have}")
    eps_meta = read_episode_table(root)
    data_tpl = str(info.get("data_path", L.DATA_PATH))
    check_videos(root, info, eps_meta)

    # the data rows of each episode, file by file
    arrays: dict[int, dict[str, np.ndarray]] = {}
    by_file: dict[tuple[int, int], list[int]] = {}
    for k, e in enumerate(eps_meta["episode_index"]):
        by_file.setdefault((int(eps_meta["data/chunk_index"][k]), int(eps_meta["data/file_index"][k])), []).append(k)
    for (chunk, fidx), rows in by_file.items():
        path = root / data_tpl.format(chunk_index=chunk, file_index=fidx)
        if not path.is_file():
            raise DatasetError(f"{path}: missing data file (meta/episodes refers to it); the dataset is incomplete")
        has_index = "index" in _read_schema(pq, path).names
        cols = ["episode_index", "frame_index"] + (["index"] if has_index else []) + list(keys)
        t = _read_table(pq, path, cols)
        ep_col = t.column("episode_index").to_numpy()
        fr_col = t.column("frame_index").to_numpy()
        ix_col = t.column("index").to_numpy() if has_index else None
        data = {key: _vectors(t.column(key), path, key, _feature_size(info, key)) for key in keys}
        for k in rows:
            e = int(eps_meta["episode_index"][k])
            sel = np.flatnonzero(ep_col == e)
            sel = sel[np.argsort(fr_col[sel], kind="stable")]
            n = int(eps_meta["length"][k])
            if len(sel) != n or (n and not np.array_equal(fr_col[sel], np.arange(n))):
                raise DatasetError(f"{path}: episode {e} has {len(sel)} frames (frame_index "
                                   f"{fr_col[sel][:1].tolist()}..) but meta/episodes says length {n}; the dataset "
                                   f"is incomplete or inconsistent")
            check_index_range(path, e, n, eps_meta, k, ix_col[sel] if ix_col is not None else None)
            arrays[k] = {key: data[key][sel] for key in keys}
    stats = read_stats(root)
    for key in keys:
        check_values(root, key, [(int(eps_meta["episode_index"][k]), arrays[k][key]) for k in sorted(arrays)], stats)

    # camera frames, video file by video file
    images: dict[int, dict[str, np.ndarray]] = {k: {} for k in arrays}
    if load_images and cameras:
        vtpl = info.get("video_path") or L.VIDEO_PATH
        size = tuple(int(s) for s in image_size) if image_size is not None else None
        for cam in cameras:
            key = L.IMAGE_PREFIX + cam
            pre = f"videos/{key}/"
            need = [pre + c for c in ("chunk_index", "file_index", "from_timestamp")]
            missing = [c for c in need if c not in eps_meta]
            if missing:
                raise DatasetError(f"{root}: meta/episodes has no {missing[0]!r} column for camera {cam}")
            groups: dict[tuple[int, int], list[int]] = {}
            for k in arrays:
                groups.setdefault((int(eps_meta[need[0]][k]), int(eps_meta[need[1]][k])), []).append(k)
            for (chunk, fidx), rows in groups.items():
                vpath = root / vtpl.format(video_key=key, chunk_index=chunk, file_index=fidx)
                if not vpath.is_file():
                    raise DatasetError(f"{vpath}: missing video (meta/episodes refers to it); the dataset is incomplete")
                lens = [int(eps_meta["length"][k]) for k in rows]
                times = np.concatenate([float(eps_meta[need[2]][k]) + np.arange(n) / fps for k, n in zip(rows, lens)])
                try:
                    frames = decode_frames(vpath, times, fps, size)
                except VideoError as e:
                    raise DatasetError(str(e)) from e
                off = np.concatenate([[0], np.cumsum(lens)])
                for j, k in enumerate(rows):
                    images[k][cam] = frames[off[j]:off[j + 1]]
    if not arrays:
        raise DatasetError(f"{root}: meta/episodes lists no episodes")
    return info, eps_meta, arrays, images


def check_integrity(root: str | Path, info: dict | None = None) -> list[str]:
    """Read every numeric vector feature of the dataset through ``read_frames``'s checks
    (whatever a recipe would use); returns the features checked."""
    info = read_info(root) if info is None else info
    keys = [k for k, f in info["features"].items() if isinstance(f, dict) and k not in L.INDEX_FEATURES
            and f.get("dtype") not in ("video", "image", "string") and len(f.get("shape", [])) == 1]
    read_frames(root, keys, (), None, False, info)
    return keys


def read_lerobot(root: str | Path, obs_mode: str, cameras: tuple[str, ...] = (), image_size=None,
                 task: str | None = None, load_images: bool = True, task_fps: float | None = None,
                 features: dict[str, str] | None = None) -> tuple[list[Episode], list[str], dict]:
    """The episodes of a v3 dataset, each with the arrays ``obs_mode`` needs; (episodes, names, info).

    ``task_fps``: the simulated task's control rate, which the dataset's fps must equal;
    ``features``: remac-ft field -> v3 feature name where the dataset names one otherwise
    (``data.keys.action=actions``), on top of ``layout.FEATURES``."""
    root = Path(root)
    info = read_info(root)
    fmap = {**L.FEATURES, **(features or {})}
    cameras = tuple(cameras) if obs_mode == "pixels" else ()
    check_layout(info, root, obs_mode, cameras, task, fmap)
    check_fps(root, float(info["fps"]), str(task), task_fps)
    fps = float(info["fps"])
    feats = info["features"]
    fields = [f for f in ("action", "qpos", "qvel", "env_state", "reward") if fmap[f] in feats]
    info, eps_meta, got, images = read_frames(root, [fmap[f] for f in fields], cameras, image_size, load_images, info)
    arrays = {k: {f: (v[fmap[f]].reshape(-1) if f == "reward" else v[fmap[f]]) for f in fields}
              for k, v in got.items()}

    tasks_text = eps_meta.get("tasks")
    seeds = eps_meta.get("seed")
    out, names = [], []
    for k in sorted(arrays):
        a = arrays[k]
        text = (tasks_text[k] or [""])[0] if tasks_text is not None else ""
        ep_task = L.task_name(text) if text else None
        if task is not None and ep_task is not None and ep_task != task:
            raise DatasetError(f"{root}: episode {eps_meta['episode_index'][k]} is a {ep_task} demonstration "
                               f"({text!r}) but the recipe's task is {task}; use the {ep_task} recipe")
        qpos = a["qpos"]
        out.append(Episode(
            action=a["action"], qpos=qpos, qvel=a.get("qvel", np.zeros_like(qpos)), env_state=a.get("env_state"),
            images=images[k], reward=a.get("reward"),
            attrs={"task": ep_task or text, "seed": int(seeds[k]) if seeds is not None and seeds[k] is not None else -1,
                   "dt": 1.0 / fps, "episode_index": int(eps_meta["episode_index"][k])},
        ))
        names.append(f"episode {int(eps_meta['episode_index'][k])}")
    return out, names, info
