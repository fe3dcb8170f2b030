"""LeRobotDataset v3 at the file level: read one from a local directory, write ALOHA episodes to one.

The ``lerobot`` package cannot share this environment (it needs Python >= 3.12 and
torch < 2.12), so the format is handled with the libraries it is made of: pyarrow for the
parquet tables, PyAV for the mp4 videos, json for ``meta/info.json``. ``layout`` holds the
layout and the feature mapping, ``writer`` the export, ``reader`` the import.
"""

from remac_ft.data.lerobot.layout import INFO_PATH, is_lerobot_root

__all__ = ["INFO_PATH", "is_lerobot_root"]
