"""``task.name=dataset``: read any robot's LeRobot v3 (or HDF5) dataset as states, actions, cameras.

Nothing here knows ALOHA. The state is the concatenation of the features ``data.keys.state``
names (default ``observation.state``), the action that of ``data.keys.action`` (default
``action``), the cameras the video features of ``data.keys.images`` (default: every video
feature, with ``task.obs=pixels``); the sizes, names and fps are the dataset's. An HDF5
folder (one ``episode_*.hdf5`` each) is read the same way with dataset paths as keys
(defaults ``observations/qpos``, ``action``, ``observations/images/<cam>``) and its ``dt``
attribute as the period. Every value passes ``data.lerobot.integrity``'s checks.

``layout`` is what a served policy's robot must send (``remac_ft.deploy``): dims, names,
cameras and the control period 1 / fps; it is saved with the checkpoint.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from remac_ft.data.dataset import LoadedEpisodes, dataset_format
from remac_ft.data.episodes import DatasetError, episode_files
from remac_ft.data.lerobot import layout as L

HDF5_DEFAULTS = {"state": ["observations/qpos"], "action": ["action"]}
LEROBOT_DEFAULTS = {"state": ["observation.state"], "action": ["action"]}
HDF5_IMAGES = "observations/images/"


@dataclass
class GenericData:
    episodes: LoadedEpisodes
    cameras: tuple[str, ...]
    layout: dict


def _keys(cfg, which: str, fmt: str) -> list[str]:
    keys = cfg.data.get("keys") if hasattr(cfg.data, "get") else None
    got = list((keys.get(which) if keys is not None else None) or [])
    if got or which == "images":
        return [str(k) for k in got]
    return list((LEROBOT_DEFAULTS if fmt == "lerobot" else HDF5_DEFAULTS)[which])


def _keys_given(cfg, which: str) -> bool:
    keys = cfg.data.get("keys") if hasattr(cfg.data, "get") else None
    return bool(keys is not None and list(keys.get(which) or []))


def _names(feat: dict, key: str, dim: int) -> list[str]:
    """A feature's per-dimension names: LeRobot writes a list, or a dict of lists (``motors``)."""
    names = feat.get("names")
    if isinstance(names, dict):
        names = [n for v in names.values() if isinstance(v, (list, tuple)) for n in v]
    if isinstance(names, (list, tuple)) and len(names) == dim and all(isinstance(n, str) for n in names):
        return [str(n) for n in names]
    return [f"{key}[{i}]" for i in range(dim)]


def _mapping_hint(what: str) -> str:
    return f"map yours with data.keys.{what}=FEATURE[,FEATURE...] (features are concatenated in order)"


def _lerobot_layout(root: Path, cfg) -> dict:
    from remac_ft.data.lerobot.reader import read_info
    from remac_ft.data.lerobot.integrity import video_features

    info = read_info(root)
    feats = info["features"]
    have = [k for k, f in feats.items() if k not in L.INDEX_FEATURES and isinstance(f, dict)
            and f.get("dtype") != "video"]
    out: dict = {"format": "lerobot", "fps": float(info["fps"]), "robot_type": info.get("robot_type")}
    for which in ("state", "action"):
        keys, names, sizes = _keys(cfg, which, "lerobot"), [], []
        for k in keys:
            if k not in feats:
                named = (f"data.keys.{which} names {k!r}" if _keys_given(cfg, which)
                         else f"the default {which} feature {k!r} (data.keys.{which} unset)")
                raise DatasetError(f"{root}: {named} is not a feature of this dataset "
                                   f"(it has {', '.join(have)}); {_mapping_hint(which)}")
            f = feats[k]
            shape = [int(s) for s in f.get("shape", [])]
            if f.get("dtype") in ("video", "image", "string") or len(shape) != 1:
                raise DatasetError(f"{root}: feature {k!r} ({f.get('dtype')} {shape}) is not a vector; "
                                   f"data.keys.{which} takes numeric features of shape [D]")
            names += _names(f, k, shape[0])
            sizes.append(shape[0])
        out[f"{which}_keys"], out[f"{which}_names"], out[f"{which}_sizes"] = keys, names, sizes
    videos = video_features(info)
    if str(cfg.task.obs) == "pixels":
        images = _keys(cfg, "images", "lerobot") or videos
        if not images:
            raise DatasetError(f"{root}: task.obs=pixels but the dataset declares no video feature; use task.obs=state")
        for k in images:
            if k not in videos:
                raise DatasetError(f"{root}: data.keys.images names {k!r}, not a video feature of this dataset "
                                   f"(video features: {', '.join(videos) or 'none'})")
            if not k.startswith(L.IMAGE_PREFIX):
                raise DatasetError(f"{root}: video feature {k!r} is not under {L.IMAGE_PREFIX}; remac-ft reads "
                                   f"cameras stored as {L.IMAGE_PREFIX}<camera>")
        out["cameras"] = [k[len(L.IMAGE_PREFIX):] for k in images]
    else:
        out["cameras"] = []
    return out


def _hdf5_layout(root: Path, cfg) -> dict:
    import h5py

    files = episode_files(root)
    out: dict = {"format": "hdf5", "robot_type": None}
    with h5py.File(files[0], "r") as f:
        dt = f.attrs.get("dt")
        out["fps"] = float(1.0 / float(dt)) if dt else None
        for which in ("state", "action"):
            keys, names, sizes = _keys(cfg, which, "hdf5"), [], []
            for k in keys:
                if k not in f or not isinstance(f[k], h5py.Dataset) or f[k].ndim != 2:
                    raise DatasetError(f"{files[0]}: data.keys.{which} names {k!r}, which is not a (T, D) array "
                                       f"of the episode file; {_mapping_hint(which)} (HDF5 dataset paths)")
                names += [f"{k}[{i}]" for i in range(f[k].shape[1])]
                sizes.append(int(f[k].shape[1]))
            out[f"{which}_keys"], out[f"{which}_names"], out[f"{which}_sizes"] = keys, names, sizes
        cams = []
        if str(cfg.task.obs) == "pixels":
            images = _keys(cfg, "images", "hdf5") or [HDF5_IMAGES + c for c in f.get("observations/images", {})]
            for k in images:
                if k not in f or f[k].ndim != 4:
                    raise DatasetError(f"{files[0]}: image key {k!r} is not a (T, H, W, 3) array")
                cams.append(k.rsplit("/", 1)[-1])
            if not cams:
                raise DatasetError(f"{files[0]}: task.obs=pixels but the episodes hold no images")
            out["image_keys"] = images
        out["cameras"] = cams
    return out


def read_layout(directory: Path, cfg) -> dict:
    """The state/action features, their names and sizes, cameras and fps, without reading frames."""
    root = Path(directory)
    fmt = dataset_format(root, str(cfg.data.format))
    lay = _lerobot_layout(root, cfg) if fmt == "lerobot" else _hdf5_layout(root, cfg)
    lay["state_dim"], lay["action_dim"] = len(lay["state_names"]), len(lay["action_names"])
    return lay


def load_generic(directory: Path, cfg, image_size=None, load_images: bool = True) -> GenericData:
    """Every episode of ``directory`` with the mapped state, action and cameras."""
    root = Path(directory)
    lay = read_layout(root, cfg)
    cams = tuple(lay["cameras"])
    pix = bool(cams) and load_images
    out = LoadedEpisodes([], [], [], [], [])
    if lay["format"] == "lerobot":
        from remac_ft.data.lerobot.reader import read_frames

        _, meta, arrays, images = read_frames(root, lay["state_keys"] + lay["action_keys"], cams, image_size, pix)
        seeds = meta.get("seed")
        for k in sorted(arrays):
            a = arrays[k]
            out.states.append(np.concatenate([a[key] for key in lay["state_keys"]], 1).astype(np.float32))
            out.actions.append(np.concatenate([a[key] for key in lay["action_keys"]], 1).astype(np.float32))
            out.images.append(np.stack([images[k][c] for c in cams], 1) if pix else None)
            out.seeds.append(int(seeds[k]) if seeds is not None and seeds[k] is not None else -1)
            out.files.append(root / f"episode_{int(meta['episode_index'][k])}")
    else:
        _read_hdf5(root, lay, pix, out)
    return GenericData(out, cams, lay)


def _read_hdf5(root: Path, lay: dict, pix: bool, out: LoadedEpisodes) -> None:
    import h5py

    from remac_ft.data.lerobot.integrity import check_values

    values: dict[str, list] = {k: [] for k in lay["state_keys"] + lay["action_keys"]}
    for i, path in enumerate(episode_files(root)):
        try:
            with h5py.File(path, "r") as f:
                arrs = {}
                for k in values:
                    if k not in f:
                        raise DatasetError(f"{path}: no {k!r} (the first episode has it)")
                    arrs[k] = np.asarray(f[k][()], dtype=np.float32)
                    values[k].append((i, arrs[k]))
                imgs = np.stack([f[k][()] for k in lay["image_keys"]], 1) if pix else None
                seed = int(f.attrs.get("seed", -1))
        except OSError as e:
            raise DatasetError(f"{path}: corrupt or unreadable episode file ({e})") from e
        lengths = {k: len(v) for k, v in arrs.items()}
        if len(set(lengths.values())) != 1:
            raise DatasetError(f"{path}: the mapped arrays have different lengths {lengths}")
        out.states.append(np.concatenate([arrs[k] for k in lay["state_keys"]], 1))
        out.actions.append(np.concatenate([arrs[k] for k in lay["action_keys"]], 1))
        out.images.append(imgs)
        out.seeds.append(seed)
        out.files.append(path)
    for k, per in values.items():
        dims = {x.shape[1] for _, x in per}
        if len(dims) != 1:
            raise DatasetError(f"{root}: {k!r} has {sorted(dims)} columns in different episodes")
        check_values(root, k, per, {})
