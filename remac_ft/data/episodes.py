"""Episode files in ACT's HDF5 layout, written atomically.

One file per episode::

    /action                        (T, 14) float
    /observations/qpos             (T, 14) float
    /observations/qvel             (T, 14) float
    /observations/env_state        (T, 7|14) float   (state observations; ours, not ACT's)
    /observations/images/<camera>  (T, H, W, 3) uint8 (pixel observations)
    attrs: sim, task, seed, dt, obs_mode

Episodes recorded by ACT's own tools (no env_state, no task attributes) load too: the
reader only requires ``/action`` and ``/observations/qpos``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np


class DatasetError(ValueError):
    """A dataset directory or episode file that cannot be used; the message says why."""


@dataclass
class Episode:
    action: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    env_state: np.ndarray | None = None
    images: dict[str, np.ndarray] = field(default_factory=dict)
    attrs: dict = field(default_factory=dict)
    reward: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.action.shape[0])


def write_episode(path: str | Path, ep: Episode) -> None:
    """Write to ``<path>.tmp`` then rename, so a crash never leaves a half-written episode."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with h5py.File(tmp, "w") as f:
        f.attrs["sim"] = True
        for k, v in ep.attrs.items():
            f.attrs[k] = v
        f.create_dataset("action", data=ep.action)
        obs = f.create_group("observations")
        obs.create_dataset("qpos", data=ep.qpos)
        obs.create_dataset("qvel", data=ep.qvel)
        if ep.env_state is not None:
            obs.create_dataset("env_state", data=ep.env_state)
        if ep.reward is not None:
            f.create_dataset("reward", data=ep.reward)
        imgs = obs.create_group("images")
        for cam, arr in ep.images.items():
            imgs.create_dataset(cam, data=arr, chunks=(1,) + arr.shape[1:], dtype="uint8")
    os.replace(tmp, path)


def read_episode(path: str | Path, cameras: tuple[str, ...] | None = None, load_images: bool = True) -> Episode:
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            if "action" not in f or "observations/qpos" not in f:
                raise DatasetError(
                    f"{path}: not an episode in ACT's layout (needs /action and /observations/qpos)"
                )
            obs = f["observations"]
            images = {}
            if load_images and "images" in obs:
                names = cameras if cameras is not None else tuple(obs["images"].keys())
                for cam in names:
                    if cam not in obs["images"]:
                        raise DatasetError(
                            f"{path}: camera {cam!r} not recorded; it has {list(obs['images'].keys())}"
                        )
                    images[cam] = obs["images"][cam][()]
            return Episode(
                action=f["action"][()].astype(np.float32),
                qpos=obs["qpos"][()].astype(np.float32),
                qvel=obs["qvel"][()].astype(np.float32) if "qvel" in obs else np.zeros_like(obs["qpos"][()], np.float32),
                env_state=obs["env_state"][()].astype(np.float32) if "env_state" in obs else None,
                images=images,
                attrs={k: (v.item() if hasattr(v, "item") else v) for k, v in f.attrs.items()},
                reward=f["reward"][()] if "reward" in f else None,
            )
    except DatasetError:
        raise
    except (OSError, KeyError) as e:
        raise DatasetError(f"{path}: corrupt or unreadable episode file ({e}); delete it and regenerate") from e


def unreadable_reason(path: str | Path) -> str | None:
    """Why an episode file cannot be read (not HDF5, truncated, not ACT's layout), or None."""
    try:
        with h5py.File(path, "r") as f:
            if "action" not in f or "observations/qpos" not in f:
                return "not an episode in ACT's layout (needs /action and /observations/qpos)"
    except (OSError, KeyError) as e:
        return f"{type(e).__name__}: {e}"
    return None


def episode_files(directory: str | Path) -> list[Path]:
    """The episode files of a dataset directory in index order (episode_0, episode_1, ...)."""
    d = Path(directory)
    if not d.is_dir():
        raise DatasetError(
            f"dataset directory {d} does not exist; create it with "
            f"`remac-ft data generate task=transfer_cube out={d}`"
        )
    files = [p for p in d.glob("*.hdf5")]
    if not files:
        raise DatasetError(f"dataset directory {d} holds no episode_*.hdf5 files; generate or copy episodes into it")

    def key(p: Path):
        stem = p.stem.rsplit("_", 1)[-1]
        return (0, int(stem), "") if stem.isdigit() else (1, 0, p.name)

    return sorted(files, key=key)
