"""JAX process settings, applied once before the first ``import jax`` of this package.

The machines this runs on are small shared CPUs: one XLA thread per process (what
``OMP_NUM_THREADS=1`` asks of torch), the CPU backend unless the user chose another, and a
persistent compilation cache, because compiling one Kinetix physics step takes tens of
seconds and every command would otherwise pay it again (``REMAC_FT_JAX_CACHE=off``
disables the cache, ``REMAC_FT_JAX_CACHE=DIR`` moves it). The cache holds machine code:
do not share one directory between machines with different CPUs.
"""

from __future__ import annotations

import os
from pathlib import Path

_DONE = False


def configure() -> None:
    global _DONE
    if _DONE:
        return
    _DONE = True
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    # XLA logs an error line for every cached CPU program it loads (a tuning-flag mismatch
    # it reports as a machine mismatch); keep C++ logging to fatal errors unless asked
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    if os.environ.get("OMP_NUM_THREADS") == "1" and "intra_op_parallelism_threads" not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                                   " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1").strip()
    import jax

    cache = os.environ.get("REMAC_FT_JAX_CACHE", str(Path.home() / ".cache" / "remac_ft" / "jax"))
    if cache.lower() not in ("off", "0", "none", ""):
        Path(cache).mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
