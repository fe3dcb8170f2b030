"""Task kinds: what a ``task.name`` means for the data, the simulator and the wire.

Importing this module is light (the config checks use its names); each kind imports what it
reads or simulates only when asked.

Three kinds are registered, and every caller asks ``task_kind(name)`` instead of testing
names itself:

* ``aloha`` -- the simulated bimanual ALOHA tasks (transfer_cube, insertion,
  transfer_cube_moving): fixed 14-D actions, state layouts of ``envs.layouts``, 50 Hz,
  scripted demonstrations generated when the dataset is missing, evaluated in MuJoCo;
* ``kinetix`` -- a Kinetix level (``kinetix_<level>``), evaluated in its JAX simulator;
* ``dataset`` -- any LeRobot v3 (or HDF5) dataset of any robot (``task.name=dataset``):
  dimensions, cameras and fps come from the data, ``data.keys.*`` map its feature
  names; there is no simulator, so it is judged offline (``remac-ft score``).
"""

from __future__ import annotations

from pathlib import Path

ALOHA_TASKS = ("transfer_cube", "insertion", "transfer_cube_moving")
DATASET_TASK = "dataset"
ALOHA_FPS = 50.0  # gym_aloha.constants.DT = 0.02 s (a copy: importing it loads MuJoCo)


class TaskKind:
    """The interface; one instance per kind in ``KINDS``."""

    kind = "?"
    simulated = True

    def matches(self, name: str) -> bool:  # pragma: no cover - interface
        raise NotImplementedError

    def ensure_dataset(self, cfg) -> Path:  # pragma: no cover - interface
        raise NotImplementedError

    def load(self, cfg, directory: Path, chunk_cameras: tuple[str, ...], image_size, load_images: bool = True):
        """(LoadedEpisodes, cameras): every episode of ``directory`` as this task reads it."""
        raise NotImplementedError  # pragma: no cover - interface

    def layout(self, cfg) -> dict | None:
        """What a served policy's robot must send (None: the simulator's own spec)."""
        return None


class AlohaTask(TaskKind):
    kind = "aloha"

    def matches(self, name):
        return name in ALOHA_TASKS

    def ensure_dataset(self, cfg) -> Path:
        from remac_ft.training.common import ensure_generated

        return ensure_generated(cfg)

    def load(self, cfg, directory, cameras, image_size, load_images=True):
        from remac_ft.data.dataset import load_episodes

        cams = tuple(cameras) if cfg.task.obs == "pixels" else ()
        eps = load_episodes(directory, str(cfg.task.obs), cams, 14, fmt=str(cfg.data.format),
                            image_size=image_size, task=str(cfg.task.name), load_images=load_images,
                            task_fps=ALOHA_FPS, features=aloha_feature_map(cfg))
        return eps, cams


def aloha_feature_map(cfg) -> dict[str, str]:
    """``data.keys.*`` for an ALOHA task: one v3 feature for the actions and one for qpos."""
    from remac_ft.data.episodes import DatasetError

    keys = cfg.data.get("keys") if hasattr(cfg.data, "get") else None
    if keys is None:
        return {}
    out = {}
    for field, key in (("action", "action"), ("qpos", "state")):
        names = list(keys.get(key) or [])
        if len(names) > 1:
            raise DatasetError(f"data.keys.{key}={','.join(names)}: an ALOHA task reads one feature as its "
                               f"{field}; concatenating features needs task.name=dataset (recipe *_dataset)")
        if names:
            out[field] = names[0]
    if list(keys.get("images") or []):
        raise DatasetError("data.keys.images is for task.name=dataset; an ALOHA task names cameras with "
                           "task.cameras=...")
    return out


class KinetixTask(TaskKind):
    kind = "kinetix"

    def matches(self, name):
        from remac_ft.kinetix.levels import is_kinetix_task

        return is_kinetix_task(name)

    def ensure_dataset(self, cfg) -> Path:
        from remac_ft.kinetix.pipeline import ensure_demos
        from remac_ft.training.common import data_dir

        return ensure_demos(cfg, data_dir(cfg))

    def load(self, cfg, directory, cameras, image_size, load_images=True):
        from remac_ft.data.dataset import load_episodes
        from remac_ft.envs.factory import action_dim

        eps = load_episodes(directory, str(cfg.task.obs), (), action_dim(cfg.task.name), fmt=str(cfg.data.format),
                            task=str(cfg.task.name), load_images=False)
        return eps, ()


class DatasetTask(TaskKind):
    kind = "dataset"
    simulated = False

    def matches(self, name):
        return name == DATASET_TASK

    def ensure_dataset(self, cfg) -> Path:
        from remac_ft.data.episodes import DatasetError

        d = Path(cfg.data.dir)
        if not d.exists():
            raise DatasetError(f"task.name=dataset reads an existing dataset, and data.dir={d} does not exist: "
                               f"point data.dir= at a LeRobot v3 root (with meta/info.json) or a folder of "
                               f"HDF5 episodes")
        return d

    def load(self, cfg, directory, cameras, image_size, load_images=True):
        from remac_ft.tasks.generic import load_generic

        g = load_generic(directory, cfg, image_size, load_images)
        return g.episodes, g.cameras

    def layout(self, cfg) -> dict:
        from remac_ft.tasks.generic import read_layout

        return read_layout(Path(cfg.data.dir), cfg)


KINDS: tuple[TaskKind, ...] = (DatasetTask(), AlohaTask(), KinetixTask())


def task_kind(name: str) -> TaskKind:
    for k in KINDS:
        if k.matches(str(name)):
            return k
    raise ValueError(f"task.name={name!r} is not a task: use one of {', '.join(ALOHA_TASKS)}, "
                     f"kinetix_<level> or {DATASET_TASK} (any LeRobot v3 / HDF5 dataset)")


def is_simulated(name: str) -> bool:
    return task_kind(name).simulated
