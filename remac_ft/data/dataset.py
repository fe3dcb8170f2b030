"""Chunk datasets over episodes (HDF5 files or a LeRobot v3 dataset), the episode split, normalization and a DataModule.

A sample is the observation at t and the actions t..t+P-1; steps past the episode end are
padded with the last action and flagged in ``is_pad`` so that every loss excludes them.
Everything is held in memory (50 state episodes are a few MB; 50 pixel episodes at
120x160 about 1 GB a camera) and returned already normalized with the *training split's*
statistics, which travel with every checkpoint.
"""

from __future__ import annotations

import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from remac_ft.data.episodes import DatasetError, Episode, episode_files, read_episode
from remac_ft.envs.layouts import STATE_LAYOUTS
from remac_ft.policies.base import ShapeMeta
from remac_ft.policies.normalize import compute_stats
from remac_ft.training.resume import ResumableLoader


def episode_state(ep: Episode, obs_mode: str, path: Path | str = "") -> np.ndarray:
    """Per-step policy state (T, S) -- the same layout as ``remac_ft.envs.aloha.state_vector``."""
    layout = STATE_LAYOUTS[obs_mode]
    if "env_state" in layout and ep.env_state is None:
        raise DatasetError(
            f"{path}: episode has no /observations/env_state, which state observations need "
            f"(episodes recorded by ACT's tools have images instead: use task.obs=pixels)"
        )
    return np.concatenate([getattr(ep, k) for k in layout], axis=1).astype(np.float32)


@dataclass
class LoadedEpisodes:
    states: list[np.ndarray]
    actions: list[np.ndarray]
    images: list[np.ndarray | None]  # (T, n_cam, H, W, 3) uint8 per episode
    seeds: list[int]
    files: list[Path]


DATA_FORMATS = ("auto", "hdf5", "lerobot")


def dataset_format(directory: str | Path, fmt: str = "auto") -> str:
    """``hdf5`` (episode_*.hdf5 files) or ``lerobot`` (a v3 root); ``auto`` looks for meta/info.json."""
    from remac_ft.data.lerobot import is_lerobot_root

    if fmt not in DATA_FORMATS:
        raise DatasetError(f"data.format must be one of {', '.join(DATA_FORMATS)}; got {fmt!r}")
    if fmt == "auto":  # a meta/ folder without info.json is a broken v3 copy: read it and say so
        d = Path(directory)
        return "lerobot" if is_lerobot_root(d) or (d / "meta").is_dir() else "hdf5"
    return fmt


def _episodes(directory, obs_mode: str, cameras: tuple[str, ...], fmt: str, image_size, task, load_images: bool,
              task_fps: float | None = None, features: dict | None = None):
    """(name, Episode) pairs of a dataset directory in either format."""
    if dataset_format(directory, fmt) == "lerobot":
        from remac_ft.data.lerobot.reader import read_lerobot

        eps, names, _ = read_lerobot(directory, obs_mode, cameras, image_size, task, load_images,
                                     task_fps=task_fps, features=features)
        return [(Path(directory) / n.replace(" ", "_"), ep) for n, ep in zip(names, eps)]
    pix = obs_mode == "pixels" and load_images
    return ((f, read_episode(f, cameras=tuple(cameras) if pix else (), load_images=pix))
            for f in episode_files(directory))


def load_episodes(directory: str | Path, obs_mode: str, cameras: tuple[str, ...] = (),
                  action_dim: int = 14, fmt: str = "auto", image_size=None, task: str | None = None,
                  load_images: bool = True, task_fps: float | None = None,
                  features: dict | None = None) -> LoadedEpisodes:
    """Every episode of ``directory`` (HDF5 files or a LeRobot v3 root, see ``dataset_format``);
    a LeRobot dataset's frames are resized to ``image_size``, its fps must equal ``task_fps``
    (when given) and ``features`` renames its features (``reader.read_lerobot``)."""
    out = LoadedEpisodes([], [], [], [], [])
    for f, ep in _episodes(directory, obs_mode, cameras, fmt, image_size, task, load_images, task_fps, features):
        if ep.action.ndim != 2 or ep.action.shape[1] != action_dim:
            raise DatasetError(
                f"{f}: action array has shape {ep.action.shape}, expected (T, {action_dim}); "
                f"this dataset does not fit a {action_dim}-D bimanual ALOHA policy"
            )
        st = episode_state(ep, obs_mode, f)
        if len(st) != len(ep.action):
            raise DatasetError(f"{f}: {len(st)} observations but {len(ep.action)} actions")
        if out.states and st.shape[1] != out.states[0].shape[1]:
            raise DatasetError(
                f"{f}: observation size {st.shape[1]} differs from {out.files[0].name}'s "
                f"{out.states[0].shape[1]}; episodes of different tasks or observation modes are mixed"
            )
        out.files.append(Path(f))
        out.states.append(st)
        out.actions.append(ep.action)
        if obs_mode == "pixels" and load_images:
            out.images.append(np.stack([ep.images[c] for c in cameras], axis=1))
        else:
            out.images.append(None)
        out.seeds.append(int(ep.attrs.get("seed", -1)))
    return out


def split_episodes(n: int, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Train/validation split by episode with a seeded mask (never by time step)."""
    if n == 1 or val_fraction <= 0:
        return list(range(n)), []
    n_val = min(n - 1, max(1, int(round(val_fraction * n))))
    perm = np.random.default_rng(seed).permutation(n)
    val = sorted(perm[:n_val].tolist())
    train = sorted(perm[n_val:].tolist())
    return train, val


def warn_empty_validation(directory, n_episodes: int, val_fraction: float, val: list[int]) -> str | None:
    """A validation split asked for (val_fraction > 0) but empty: say so, once, loudly."""
    if val_fraction <= 0 or val:
        return None
    msg = (f"{directory}: {n_episodes} episode{'s' if n_episodes != 1 else ''} leave no validation episode "
           f"(data.val_fraction={val_fraction:g} splits by episode): nothing will measure overfitting and the "
           f"offline score has no held-out episode; record more episodes, or set data.val_fraction=0 to "
           f"train without validation on purpose")
    warnings.warn(msg, stacklevel=2)
    print(f"[remac-ft] warning: {msg}", file=sys.stderr)
    return msg


class ChunkDataset(Dataset):
    """(observation_t, actions_{t..t+P-1}, is_pad) over a set of episodes, normalized."""

    def __init__(self, eps: LoadedEpisodes, indices: list[int], chunk_size: int, stats: dict):
        self.P = int(chunk_size)
        self.stats = stats
        s_mean, s_std = stats["state_mean"].numpy(), stats["state_std"].numpy()
        a_mean, a_std = stats["action_mean"].numpy(), stats["action_std"].numpy()
        self.states = [torch.from_numpy((eps.states[i] - s_mean) / s_std).float() for i in indices]
        self.actions = [torch.from_numpy((eps.actions[i] - a_mean) / a_std).float() for i in indices]
        self.images = [torch.from_numpy(eps.images[i]) if eps.images[i] is not None else None for i in indices]
        self.index = [(e, t) for e in range(len(indices)) for t in range(len(self.actions[e]))]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        e, t = self.index[i]
        acts = self.actions[e]
        T = len(acts)
        idx = torch.arange(t, t + self.P)
        is_pad = idx >= T
        chunk = acts[idx.clamp(max=T - 1)]
        item = {"state": self.states[e][t], "actions": chunk, "is_pad": is_pad, "index": i}
        if self.images[e] is not None:
            item["images"] = self.images[e][t].permute(0, 3, 1, 2).float() / 255.0
        return item


def extend_splits(dm, cls: type, **attrs) -> None:
    """Serve a DataModule's splits as ``cls`` (a ChunkDataset subclass that adds keys to each
    item: A2C2's observations along the chunk, VLASH's longer action window), in place."""
    for ds in (dm.train_set, dm.val_set):
        if ds is not None:
            ds.__class__ = cls
            for k, v in attrs.items():
                setattr(ds, k, v)


def batch_obs(batch: dict) -> dict:
    obs = {"state": batch["state"]}
    if "images" in batch:
        obs["images"] = batch["images"]
    return obs


class ChunkDataModule(L.LightningDataModule):
    """Loads a dataset directory once, splits it by episode and serves chunk batches."""

    def __init__(self, directory: str | Path, obs_mode: str, chunk_size: int, batch_size: int,
                 cameras: tuple[str, ...] = (), image_size: tuple[int, int] = (120, 160),
                 val_fraction: float = 0.1, split_seed: int = 0, num_workers: int = 0,
                 seed: int = 0, stats: dict | None = None, action_dim: int = 14, fmt: str = "auto",
                 task: str | None = None, episodes: LoadedEpisodes | None = None):
        """``episodes``: already loaded (by the task's kind, ``remac_ft.tasks``); ``cameras`` are
        then the ones they hold."""
        super().__init__()
        self.directory = Path(directory)
        self.obs_mode = obs_mode
        self.cameras = tuple(cameras) if obs_mode == "pixels" or episodes is not None else ()
        self.image_size = tuple(image_size)
        self.chunk_size = chunk_size
        self.batch_size = batch_size
        self.num_workers = num_workers
        self.seed = seed
        self.format = dataset_format(self.directory, fmt)
        self.eps = episodes if episodes is not None else load_episodes(
            self.directory, obs_mode, self.cameras, action_dim, fmt=self.format, image_size=self.image_size, task=task)
        self.train_idx, self.val_idx = split_episodes(len(self.eps.actions), val_fraction, split_seed)
        warn_empty_validation(self.directory, len(self.eps.actions), val_fraction, self.val_idx)
        if stats is None:
            stats = compute_stats(
                np.concatenate([self.eps.states[i] for i in self.train_idx]),
                np.concatenate([self.eps.actions[i] for i in self.train_idx]),
            )
        elif stats["state_mean"].shape[0] != self.eps.states[0].shape[1]:
            raise DatasetError(
                f"{self.directory}: observation size {self.eps.states[0].shape[1]} does not match the "
                f"checkpoint's statistics ({stats['state_mean'].shape[0]}); the policy was trained on other data"
            )
        self.stats = stats
        self.train_set = ChunkDataset(self.eps, self.train_idx, chunk_size, stats)
        self.val_set = ChunkDataset(self.eps, self.val_idx, chunk_size, stats) if self.val_idx else None
        if self.eps.images[0] is not None:
            h, w = self.eps.images[0].shape[2:4]
            self.image_size = (int(h), int(w))

    @property
    def shape_meta(self) -> ShapeMeta:
        return ShapeMeta(state_dim=int(self.eps.states[0].shape[1]), action_dim=int(self.eps.actions[0].shape[1]),
                         cameras=self.cameras, image_size=self.image_size)

    @property
    def data_seeds(self) -> list[int]:
        return self.eps.seeds

    def train_dataloader(self):
        drop_last = len(self.train_set) > self.batch_size
        trainer = getattr(self, "trainer", None)
        if trainer is None or trainer.world_size == 1:  # resumable mid-epoch (the same order)
            return ResumableLoader(self.train_set, self.batch_size, drop_last, self.seed, self.num_workers)
        g = torch.Generator().manual_seed(self.seed)  # DDP: Lightning puts in a DistributedSampler
        return DataLoader(self.train_set, batch_size=self.batch_size, shuffle=True, drop_last=drop_last,
                          generator=g, num_workers=self.num_workers, persistent_workers=self.num_workers > 0)

    def val_dataloader(self):
        if self.val_set is None:
            return []
        return DataLoader(self.val_set, batch_size=self.batch_size, shuffle=False, num_workers=0)
