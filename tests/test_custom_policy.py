"""A user's own policy end to end: the runnable example, ``policy.module=`` and policies
installed through the ``remac_ft.policies`` entry-point group, driven through the CLI."""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from remac_ft.cli import main
from remac_ft.config.loader import ConfigError, load_config
from remac_ft.policies.registry import POLICY_REGISTRY, ENTRY_POINT_GROUP, policy_class

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "custom_policy.py"


@pytest.fixture(scope="module")
def demos(tc_demos):
    return tc_demos


def _env(*paths) -> dict:
    pp = os.pathsep.join([*map(str, paths), str(REPO), os.environ.get("PYTHONPATH", "")])
    return {**os.environ, "PYTHONPATH": pp, "OMP_NUM_THREADS": "1"}


def test_example_runs_at_smoke_size(demos, tmp_path):
    res = subprocess.run([sys.executable, str(EXAMPLE), "--smoke", "--data", str(demos), "--out", str(tmp_path),
                          "--workers", "1"], capture_output=True, text=True, timeout=600, env=_env(),
                         cwd=str(tmp_path))
    assert res.returncode == 0, res.stderr[-3000:]
    assert "merged MLPChunkPolicy vs adapted" in res.stdout
    out = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert out["policies"]["base"] == out["policies"]["remac"] == "mlp_chunk"
    assert {(c["method"], c["delay"], c["horizon"]) for c in out["cells"]} == {("naive", 2, 8), ("remac", 2, 8)}
    assert all(c["episodes"] == 2 for c in out["cells"])
    for name in ("base", "merged"):  # plain checkpoints of the example's own class
        assert json.loads((tmp_path / name / "config.json").read_text())["policy_type"] == "mlp_chunk"


def _forget(policy_type: str, *modules: str) -> None:
    POLICY_REGISTRY.pop(policy_type, None)
    for m in modules:
        sys.modules.pop(m, None)


def test_policy_module_registers_a_policy_for_the_cli(demos, tmp_path, capsys, monkeypatch):
    _forget("mlp_chunk")
    assert main(["validate", "recipe=flow_transfer_cube", "policy=mlp_chunk"]) == 2
    err = capsys.readouterr().err
    assert "unknown policy type 'mlp_chunk'" in err and "registered: act, diffusion, flow" in err
    assert "policy.module=" in err and ENTRY_POINT_GROUP in err  # says how to register

    run = tmp_path / "run"
    monkeypatch.chdir(REPO)  # a path relative to the working directory
    assert main(["pretrain", "recipe=flow_transfer_cube", "policy=mlp_chunk", "policy.module=examples/custom_policy.py",
                 "smoke=true", f"data.dir={demos}", f"run_dir={run}", "logger=none", "pretrain.max_steps=2"]) == 0
    assert json.loads((run / "base" / "config.json").read_text())["policy_type"] == "mlp_chunk"

    # a later command on the run, from another working directory, imports the module again
    # from the recipe the run saved (the path saved resolved)
    _forget("mlp_chunk", "remac_ft_user_policy_custom_policy")
    monkeypatch.chdir(tmp_path)
    cfg = load_config([f"ckpt={run}"], command="eval")
    assert cfg.policy.type == "mlp_chunk" and cfg.policy.module == str(EXAMPLE)
    assert policy_class("mlp_chunk").__name__ == "MLPChunkPolicy"
    from remac_ft.checkpoint import load_policy

    assert type(load_policy(run / "base")[0]).__name__ == "MLPChunkPolicy"

    with pytest.raises(ConfigError, match="policy.module=nosuch_pkg.policy: No module named 'nosuch_pkg'"):
        load_config(["recipe=flow_transfer_cube", "policy.module=nosuch_pkg.policy"])


def test_policy_module_found_in_the_cwd_is_saved_as_its_file(tmp_path, monkeypatch):
    """A top-level module imported only because it sits in the working directory is saved
    as its absolute path; a module on sys.path keeps its name."""
    (tmp_path / "cwd_only_policy_mod.py").write_text("LOADED = True\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    try:
        cfg = load_config(["recipe=flow_transfer_cube", "policy.module=cwd_only_policy_mod"])
        assert cfg.policy.module == str(tmp_path / "cwd_only_policy_mod.py")
        assert load_config(["recipe=flow_transfer_cube", "policy.module=json"]).policy.module == "json"
    finally:
        sys.modules.pop("cwd_only_policy_mod", None)


def _plugin_site(root: Path) -> Path:
    """An installed distribution as pip leaves it: a package and its .dist-info with entry points."""
    site = root / "site"
    (site / "mlp_plugin").mkdir(parents=True)
    (site / "mlp_plugin" / "__init__.py").write_text("")
    (site / "mlp_plugin" / "policy.py").write_text(textwrap.dedent("""
        from custom_policy import MLPChunkPolicy   # examples/ on the path

        class PluginPolicy(MLPChunkPolicy):         # not decorated: the entry point registers it
            policy_type = "mlp_plugin"
    """))
    info = site / "mlp_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: mlp-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        f"[{ENTRY_POINT_GROUP}]\nmlp_plugin = mlp_plugin.policy:PluginPolicy\nbroken = mlp_plugin.policy:Missing\n")
    return site


def test_entry_point_policy_fits_and_merges_through_the_cli(demos, tmp_path, monkeypatch, capsys):
    site = _plugin_site(tmp_path)
    recipe = tmp_path / "mlp_plugin_tc.yaml"
    recipe.write_text(textwrap.dedent("""
        name: mlp_plugin_tc
        policy: {type: mlp_plugin, chunk_size: 16, hidden_dim: 32}
        remac: {q_max: 4}
        eval: {methods: [naive, remac], delays: [2], horizons: [8]}
    """))
    run = tmp_path / "run"
    res = subprocess.run(
        [sys.executable, "-m", "remac_ft.cli", "fit", f"recipe={recipe}", "smoke=true", f"data.dir={demos}",
         f"run_dir={run}", "logger=none", "pretrain.max_steps=4", "remac.train.max_steps=4", "eval.episodes=1",
         "task.episode_len=60"],
        capture_output=True, text=True, timeout=600, env=_env(site, REPO / "examples"), cwd=str(tmp_path))
    assert res.returncode == 0, res.stderr[-3000:]
    assert json.loads((run / "base" / "config.json").read_text())["policy_type"] == "mlp_plugin"
    assert json.loads((run / "remac" / "config.json").read_text())["metrics"]["steps"] == 4
    cells = json.loads((run / "eval_fit" / "results.json").read_text())["cells"]
    assert sorted(c["method"] for c in cells) == ["naive", "remac"]

    # merge in this process: the type is found through the entry point alone
    monkeypatch.syspath_prepend(str(REPO / "examples"))
    monkeypatch.syspath_prepend(str(site))
    importlib.invalidate_caches()
    _forget("mlp_plugin", "mlp_plugin", "mlp_plugin.policy")
    assert main(["merge", f"ckpt={run}"]) == 0
    assert json.loads((run / "merged" / "config.json").read_text())["policy_type"] == "mlp_plugin"
    assert POLICY_REGISTRY["mlp_plugin"].__module__ == "mlp_plugin.policy"

    # an entry point that does not load is named, with its package
    assert main(["validate", "recipe=flow_transfer_cube", "policy=broken"]) == 2
    err = capsys.readouterr().err
    assert "entry point broken = mlp_plugin.policy:Missing" in err and "mlp-plugin" in err
    _forget("mlp_plugin", "mlp_plugin", "mlp_plugin.policy")
