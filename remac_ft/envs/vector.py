"""Many ALOHA episodes stepped together, with the physics in worker processes.

Evaluation batches one policy call over many episodes; the physics then dominates, and
MuJoCo steps hold the GIL, so the environments live in ``workers`` processes (the
"spawn" context: no forked MuJoCo/EGL or torch state). Environment i lives in worker
i % workers, so a partly filled batch still uses every worker. ``workers=0`` keeps
everything in this process (tests, debugging).

Observations come back stacked as the policy runner wants them:
``{"state": (n, S) float32 (remac_ft.envs.aloha.state_vector), "images": (n, n_cam, H, W, 3) uint8}``
(images only for pixel observations, cameras in the order given).
"""

from __future__ import annotations

import multiprocessing as mp
import traceback
from typing import Sequence

import numpy as np

from remac_ft.envs.aloha import SUCCESS_REWARD, AlohaEnv, state_vector


class _EnvGroup:
    """The environments one process holds; used in-process and inside each worker."""

    def __init__(self, n: int, env_kwargs: dict):
        self.envs = [AlohaEnv(**env_kwargs) for _ in range(n)]
        self.obs_mode = env_kwargs["obs_mode"]

    def _pack(self, env: AlohaEnv, obs: dict):
        images = None
        if self.obs_mode == "pixels":
            images = np.stack([obs["images"][c] for c in env.cameras])
        return state_vector(obs, self.obs_mode), images

    def reset(self, items):
        return [self._pack(self.envs[j], self.envs[j].reset(seed)[0]) for j, seed in items]

    def step(self, items):
        out = []
        for j, action in items:
            obs, reward, success, _, _ = self.envs[j].step(action)
            out.append((*self._pack(self.envs[j], obs), reward, success))
        return out

    def displace(self, j, offset):
        self.envs[j].displace_object(offset)


def _worker(conn, n: int, env_kwargs: dict) -> None:
    try:
        group = _EnvGroup(n, env_kwargs)
        conn.send(("ok", None))
    except BaseException:
        conn.send(("error", traceback.format_exc()))
        return
    while True:
        try:
            cmd, args = conn.recv()
        except (EOFError, KeyboardInterrupt):
            return
        if cmd == "close":
            conn.send(("ok", None))
            return
        try:
            conn.send(("ok", getattr(group, cmd)(*args)))
        except BaseException:
            conn.send(("error", traceback.format_exc()))


class VectorAlohaEnv:
    def __init__(self, n_envs: int, workers: int = 0, task: str = "transfer_cube", obs_mode: str = "state",
                 cameras: Sequence[str] = ("top",), image_size: Sequence[int] = (120, 160),
                 episode_len: int | None = None):
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        self.n_envs = int(n_envs)
        self.workers = min(max(int(workers), 0), self.n_envs)
        self.obs_mode = obs_mode
        env_kwargs = {"task": task, "obs_mode": obs_mode, "cameras": tuple(cameras),
                      "image_size": tuple(int(x) for x in image_size), "episode_len": episode_len}
        self._local: _EnvGroup | None = None
        self._conns: list = []
        self._procs: list = []
        self.n_active = 0
        if self.workers == 0:
            self._local = _EnvGroup(self.n_envs, env_kwargs)
        else:
            ctx = mp.get_context("spawn")
            for w in range(self.workers):
                parent, child = ctx.Pipe()
                n_local = len(range(w, self.n_envs, self.workers))
                proc = ctx.Process(target=_worker, args=(child, n_local, env_kwargs), daemon=True,
                                   name=f"aloha-env-{w}")
                proc.start()
                child.close()
                self._conns.append(parent)
                self._procs.append(proc)
            try:
                for w in range(self.workers):
                    self._recv(w)
            except BaseException:
                self.close()
                raise

    # -- plumbing -----------------------------------------------------------------------
    def _where(self, i: int) -> tuple[int, int]:
        return (0, i) if self._local is not None else (i % self.workers, i // self.workers)

    def _recv(self, w: int):
        try:
            status, payload = self._conns[w].recv()
        except EOFError:
            raise RuntimeError(f"env worker {w} died (exit code {self._procs[w].exitcode})") from None
        if status == "error":
            raise RuntimeError(f"env worker {w} failed:\n{payload}")
        return payload

    def _scatter(self, cmd: str, items: dict[int, list]) -> dict[int, list]:
        """Run ``cmd`` on every worker's items at once; results keyed by global env index."""
        per_worker: dict[int, list] = {}
        order: dict[int, list] = {}
        for i, payload in items.items():
            w, j = self._where(i)
            per_worker.setdefault(w, []).append((j, payload))
            order.setdefault(w, []).append(i)
        if self._local is not None:
            results = {w: getattr(self._local, cmd)(batch) for w, batch in per_worker.items()}
        else:
            for w, batch in per_worker.items():
                self._conns[w].send((cmd, (batch,)))
            results = {w: self._recv(w) for w in per_worker}
        return {i: r for w in results for i, r in zip(order[w], results[w])}

    def _obs(self) -> dict:
        obs = {"state": self._state.copy()}
        if self._images is not None:
            obs["images"] = self._images.copy()
        return obs

    # -- API ------------------------------------------------------------------------------
    def reset(self, seeds: Sequence[int]) -> dict:
        """Start episodes on the first ``len(seeds)`` environments (the others idle)."""
        m = len(seeds)
        if not 1 <= m <= self.n_envs:
            raise ValueError(f"reset needs 1..{self.n_envs} seeds, got {m}")
        out = self._scatter("reset", {i: int(s) for i, s in enumerate(seeds)})
        self.n_active = m
        self._state = np.stack([out[i][0] for i in range(m)])
        self._images = None if out[0][1] is None else np.stack([out[i][1] for i in range(m)])
        return self._obs()

    def step(self, actions: np.ndarray, mask: np.ndarray | None = None):
        """Step the active environments with ``actions`` (n_active, 14). ``mask`` (n_active,)
        bool steps only those (finished episodes); the others keep their last observation
        and report reward 0. Returns (obs, rewards (n,), successes (n,))."""
        m = self.n_active
        actions = np.asarray(actions, dtype=np.float64)
        if m == 0:
            raise RuntimeError("step before reset")
        if actions.ndim != 2 or actions.shape[0] != m:
            raise ValueError(f"actions must be ({m}, action_dim), got {actions.shape}")
        idx = range(m) if mask is None else np.flatnonzero(np.asarray(mask, dtype=bool))
        out = self._scatter("step", {int(i): actions[i] for i in idx})
        rewards = np.zeros(m)
        successes = np.zeros(m, dtype=bool)
        for i, (state, images, reward, success) in out.items():
            self._state[i] = state
            if images is not None:
                self._images[i] = images
            rewards[i] = reward
            successes[i] = success or reward >= SUCCESS_REWARD
        return self._obs(), rewards, successes

    def displace(self, i: int, offset) -> None:
        """Move environment i's object by ``offset`` (x, y) metres (seen from the next step)."""
        if not 0 <= i < self.n_active:
            raise IndexError(f"env {i} is not active (n_active={self.n_active})")
        w, j = self._where(i)
        if self._local is not None:
            self._local.displace(j, offset)
        else:
            self._conns[w].send(("displace", (j, list(offset))))
            self._recv(w)

    def close(self) -> None:
        for conn in self._conns:
            try:
                conn.send(("close", None))
                conn.recv()
            except (OSError, EOFError, BrokenPipeError):
                pass
        for proc in self._procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=1)
        for conn in self._conns:
            conn.close()
        self._conns, self._procs = [], []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
