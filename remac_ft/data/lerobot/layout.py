"""The v3 layout (paths, feature names, column types) and how remac-ft's arrays map onto it.

Follows LeRobot's ``datasets/utils.py`` path templates and ``DEFAULT_FEATURES`` and
gym-aloha's feature names (``observation.state`` = the 14 joint positions, ``action``,
``observation.images.<camera>``). What a state policy also needs has LeRobot's names for
it: joint velocities -> ``observation.velocity`` (as in LeRobot's real-ALOHA datasets) and
the object pose -> ``observation.environment_state`` (LeRobot's ``OBS_ENV_STATE``).
"""

from __future__ import annotations

from pathlib import Path

CODEBASE_VERSION = "v3.0"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_DIR = "meta/episodes"
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"
EPISODES_PATH = EPISODES_DIR + "/" + CHUNK_FILE + ".parquet"
CHUNKS_SIZE = 1000  # LeRobot's defaults: files per chunk dir, MB per data / video file
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200

#: remac-ft Episode field -> v3 feature
FEATURES = {
    "qpos": "observation.state",
    "qvel": "observation.velocity",
    "env_state": "observation.environment_state",
    "action": "action",
    "reward": "next.reward",
}
IMAGE_PREFIX = "observation.images."
#: the bookkeeping columns every v3 data file has (LeRobot's DEFAULT_FEATURES)
INDEX_FEATURES = {
    "timestamp": "float32",
    "frame_index": "int64",
    "episode_index": "int64",
    "index": "int64",
    "task_index": "int64",
}

_ARM = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper")
MOTORS = [f"{side}_{j}" for side in ("left", "right") for j in _ARM]
#: object pose of each task (the size of env_state; remac_ft.envs.aloha.TASKS holds the same)
ENV_STATE_NAMES = {
    "transfer_cube": [f"cube_{k}" for k in ("x", "y", "z", "qw", "qx", "qy", "qz")],
    "insertion": [f"{o}_{k}" for o in ("peg", "socket") for k in ("x", "y", "z", "qw", "qx", "qy", "qz")],
}
#: task names <-> the natural-language task of meta/tasks.parquet (gym-aloha's wording)
TASK_TEXT = {
    "transfer_cube": "Pick up the cube with the right arm and transfer it to the left arm.",
    "insertion": "Insert the peg into the socket.",
}


def is_lerobot_root(directory: str | Path) -> bool:
    """A v3 dataset root is recognised by its ``meta/info.json``."""
    return (Path(directory) / INFO_PATH).is_file()


def task_name(text: str) -> str | None:
    """remac-ft's task name for a task description (or the name itself), else None."""
    for name, t in TASK_TEXT.items():
        if text in (name, t):
            return name
    return None
