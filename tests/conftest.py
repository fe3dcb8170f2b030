"""Shared test settings."""

import importlib.util
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def load_benchmark(name: str):
    """benchmarks/<name>.py as a module (the scripts are not a package), registered in
    sys.modules so that dataclasses and pickling-free introspection inside it work."""
    spec = importlib.util.spec_from_file_location(f"{name}_t", ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Tiny models: a second intra-op thread only adds contention on a shared 2-core box."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def tc_demos(tmp_path_factory):
    """Two scripted transfer-cube demonstrations (seed 0), shared by the modules that train."""
    from remac_ft.data.generate import GenerateSpec, generate

    out = tmp_path_factory.mktemp("tc_demos") / "tc"
    generate(GenerateSpec(task="transfer_cube", episodes=2, seed=0, workers=1), out, progress=False)
    return out
