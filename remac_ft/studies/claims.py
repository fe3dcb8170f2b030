"""Claim files: two engines on one study (on one machine or on several sharing ``runs/``)
never run one job twice. An engine claims a job by creating ``<runs>/claims/<key>.claim``
exclusively (``O_CREAT | O_EXCL``, atomic on a local disk and on NFSv3+), holding its host and
pid, and touches its claims every ``HEARTBEAT_S`` while it holds them. A claim is stale, and
taken over, when its holder is a dead process of this host or its file has not been touched
for ``STALE_S`` (a dead node of a cluster, whose pid this host cannot check).
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
from pathlib import Path

HEARTBEAT_S = 30.0
STALE_S = 300.0


def _holder(f: Path) -> dict | None:
    try:
        return json.loads(f.read_text() or "{}")
    except (OSError, ValueError):
        return None


def _alive(h: dict | None, f: Path) -> bool:
    if h is None:  # being written this instant, or unreadable: not ours to take
        return True
    try:
        age = time.time() - f.stat().st_mtime
    except FileNotFoundError:
        return False
    if age > STALE_S:
        return False
    if h.get("host") == socket.gethostname():
        try:
            os.kill(int(h.get("pid", 0)), 0)
        except ProcessLookupError:
            return False
        except (PermissionError, ValueError):
            return True
    return True


class Claims:
    """The claims one engine holds (under ``folder``), kept fresh by a heartbeat thread."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.held: dict[str, Path] = {}
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None

    def path(self, key: str) -> Path:
        return self.folder / f"{key}.claim"

    def holder(self, key: str) -> dict | None:
        """Who holds ``key`` now (None when nobody alive does)."""
        f = self.path(key)
        if not f.exists():
            return None
        h = _holder(f)
        return (h or {}) if _alive(h, f) else None

    def take(self, key: str) -> bool:
        """Claim ``key``; False when another live engine holds it."""
        self.folder.mkdir(parents=True, exist_ok=True)
        f = self.path(key)
        if f.exists():
            if _alive(_holder(f), f):
                return False
            f.unlink(missing_ok=True)  # its holder died: take it over
        try:
            fd = os.open(f, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return False
        os.write(fd, json.dumps({"host": socket.gethostname(), "pid": os.getpid(), "since": time.time()}).encode())
        os.close(fd)
        with self._lock:
            self.held[key] = f
        self._start()
        return True

    def release(self, key: str) -> None:
        with self._lock:
            f = self.held.pop(key, None)
        if f is not None:
            f.unlink(missing_ok=True)

    def release_all(self) -> None:
        for k in list(self.held):
            self.release(k)
        self._stop.set()

    def _start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._beat, daemon=True, name="study-claims")
            self._thread.start()

    def _beat(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            with self._lock:
                files = list(self.held.values())
            for f in files:
                try:
                    os.utime(f)
                except FileNotFoundError:
                    pass
