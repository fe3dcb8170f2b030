"""Where jobs run: ``local`` (a process pool, one torch thread a process, sized to the cores
by default) or ``ray`` (each job a Ray task declaring its CPUs and GPUs, on a local instance or
a user's cluster: ``address=auto`` or ``ray://HOST:PORT``).

A job is a plain dict (``graph.command_args``): its kind and the key=value arguments of the
``remac-ft`` command it is, so a worker needs no spec, only this package and the shared
``runs/`` (on a cluster every node must see one filesystem at the same path: the job writes
its checkpoint and results there, and the engine reads them back to decide what is done).
"""

from __future__ import annotations

import os
import time
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path


def _link_base(run: Path, base: Path) -> None:
    """RUN/base -> ``base`` (a relative link: runs/ may move), unless it is RUN/base itself."""
    run.mkdir(parents=True, exist_ok=True)
    if not (run / "base").exists() and run / "base" != base:
        (run / "base").symlink_to(os.path.relpath(base, run))


def run_payload(payload: dict) -> dict:
    """Run one job in this process; returns its wall time."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    from remac_ft.config.loader import load_config

    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1") or 1))
    t0 = time.time()
    kind, args = payload["kind"], payload["args"]
    if kind == "base":
        from remac_ft.training.pretrain import run_pretrain

        run_pretrain(load_config(args, command="pretrain"))
    elif kind in ("expert", "demos"):  # a Kinetix pipeline's step (remac_ft.kinetix.pipeline)
        from remac_ft.kinetix import pipeline
        from remac_ft.training.common import data_dir

        cfg = load_config(args, command="fit")
        if kind == "expert":
            pipeline.train_expert(cfg, int(payload["seed"]))
        else:
            pipeline.ensure_demos(cfg, data_dir(cfg))
    elif kind == "link":  # a run whose base is another run's
        _link_base(Path(payload["run"]), Path(payload["base"]))
    elif kind == "finetune":  # what remac.method / remac.a2c2 ask for (remac_ft.remac.plan)
        from remac_ft.remac.fit import train_finetune

        run, base = Path(payload["run"]), Path(payload["base"])
        _link_base(run, base)
        train_finetune(load_config(args, command="fit"), base, skip_done=True)
    elif kind == "eval":
        from remac_ft.execution.evaluate import run_eval

        run_eval(load_config(args, command="eval"))
        if payload.get("sidecar"):  # how the evaluation was made (grid stages find their cells by it)
            from remac_ft.execution.report import write_json

            write_json(Path(payload["sidecar"]["path"]), payload["sidecar"]["settings"])
    else:
        raise ValueError(f"unknown job kind {kind!r}")
    return {"key": payload["key"], "wall_s": time.time() - t0}


def _one_thread() -> None:
    os.environ["OMP_NUM_THREADS"] = os.environ.get("STUDY_THREADS", "1")


class LocalExecutor:
    """A pool of ``jobs`` processes (default: the cores); each job runs torch on one thread."""

    name = "local"

    def __init__(self, jobs: int | None = None):
        import multiprocessing as mp

        self.slots = max(1, jobs or os.cpu_count() or 1)
        # spawn: the engine holds a heartbeat thread, and a forked torch is not safe
        self.pool = ProcessPoolExecutor(self.slots, mp_context=mp.get_context("spawn"), initializer=_one_thread)
        self.running: dict[Future, str] = {}

    def submit(self, payload: dict, cpus: int = 1, gpus: float = 0) -> None:
        self.running[self.pool.submit(run_payload, payload)] = payload["key"]

    def wait(self, timeout: float) -> list[tuple[str, dict | None, BaseException | None]]:
        """The jobs that finished within ``timeout``: (key, result, error)."""
        if not self.running:
            return []
        done, _ = wait(list(self.running), timeout=timeout, return_when=FIRST_COMPLETED)
        out = []
        for f in done:
            key = self.running.pop(f)
            err = f.exception()
            out.append((key, None if err else f.result(), err))
        return out

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class RayExecutor:
    """Each job a Ray task (``num_cpus``, ``num_gpus``); ``address`` as ``ray.init`` takes it."""

    name = "ray"

    def __init__(self, address: str | None = "auto", jobs: int | None = None, **init_kwargs):
        try:
            import ray
        except ImportError:
            raise ImportError("executor=ray needs Ray: pip install 'remac-ft[ray]'") from None
        self.ray = ray
        if not ray.is_initialized():  # address=local: a new instance on this machine
            ray.init(address=None if address == "local" else address, **init_kwargs, log_to_driver=False,
                     include_dashboard=False)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.slots = max(1, jobs or cpus)
        # every task: this package from the same path (a shared checkout), one torch thread
        env = {"OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}
        if os.environ.get("PYTHONPATH"):
            env["PYTHONPATH"] = os.environ["PYTHONPATH"]
        self.env = {"env_vars": env}
        self.task = ray.remote(run_payload)
        self.running: dict = {}

    def submit(self, payload: dict, cpus: int = 1, gpus: float = 0) -> None:
        # max_retries=0: a task lost with its node is rescheduled by the engine, which checks
        # the claim and the disk first (a retry by Ray could run a job that finished)
        ref = self.task.options(num_cpus=cpus, num_gpus=gpus, max_retries=0, runtime_env=self.env).remote(payload)
        self.running[ref] = payload["key"]

    def wait(self, timeout: float) -> list[tuple[str, dict | None, BaseException | None]]:
        if not self.running:
            return []
        done, _ = self.ray.wait(list(self.running), num_returns=1, timeout=timeout)
        out = []
        for ref in done:
            key = self.running.pop(ref)
            try:
                out.append((key, self.ray.get(ref), None))
            except Exception as e:  # noqa: BLE001 - a task's error (or its node's death) is the job's
                out.append((key, None, e))
        return out

    def close(self) -> None:
        pass  # the cluster (or a caller's ray.init) outlives the engine


def make(executor: str, jobs: int | None = None, address: str | None = None):
    if executor == "local":
        return LocalExecutor(jobs)
    if executor == "ray":
        return RayExecutor(address or "auto", jobs)
    raise ValueError(f"executor must be local or ray; got {executor!r}")
