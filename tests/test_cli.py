"""The ``remac-ft`` command line: ls, validate, help, exit codes, data generate/info."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import h5py
import pytest
import yaml

from remac_ft.cli import COMMANDS, main

REPO = Path(__file__).resolve().parents[1]
RECIPE_FILES = sorted(p.stem for p in (REPO / "recipes").glob("*.yaml"))


def test_ls_lists_every_recipe(capsys):
    assert main(["ls"]) == 0
    out = capsys.readouterr().out.splitlines()
    names = [line.split()[0] for line in out]
    assert names == RECIPE_FILES
    for line in out:
        assert len(line.split(maxsplit=1)) == 2  # name + description


def test_top_level_help(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "usage: remac-ft" in out
    for cmd in COMMANDS:
        assert cmd in out
    assert "episodes=" in out and "eval.episodes" in out  # the alias table
    assert main([]) == 2


@pytest.mark.parametrize("cmd", COMMANDS)
@pytest.mark.parametrize("flag", ["--help", "-h"])
def test_every_command_has_help(cmd, flag, capsys):
    assert main(cmd.split() + [flag]) == 0
    out = capsys.readouterr().out
    assert f"usage: remac-ft {cmd}" in out
    assert "example" in out


def test_help_command_and_data_group(capsys):
    assert main(["help", "eval"]) == 0
    assert "usage: remac-ft eval" in capsys.readouterr().out
    assert main(["data", "--help"]) == 0
    out = capsys.readouterr().out
    assert "data generate" in out and "data info" in out


def test_validate_prints_resolved_yaml(capsys):
    assert main(["validate", "recipe=act_transfer_cube", "pretrain.max_steps=5", "smoke=true"]) == 0
    d = yaml.safe_load(capsys.readouterr().out)
    assert d["pretrain"]["max_steps"] == 5 and d["name"] == "act_transfer_cube"
    assert d["run_dir"] == "runs/act_transfer_cube_smoke"
    assert main(["validate", "eval", "recipe=act_transfer_cube", "episodes=3"]) == 0
    assert yaml.safe_load(capsys.readouterr().out)["eval"]["episodes"] == 3


def test_validate_unknown_key_exits_2(capsys):
    assert main(["validate", "recipe=act_transfer_cube", "pretrain.max_step=5"]) == 2
    err = capsys.readouterr().err
    assert "unknown key 'pretrain.max_step'; did you mean pretrain.max_steps" in err
    assert "Traceback" not in err


def test_validate_unknown_key_exits_2_subprocess():
    script = Path(sys.executable).with_name("remac-ft")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "remac_ft.cli"]
    r = subprocess.run(cmd + ["validate", "recipe=act_transfer_cube", "pretrain.max_step=5"],
                       capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 2
    assert "unknown key 'pretrain.max_step'; did you mean pretrain.max_steps" in r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""


@pytest.mark.parametrize("args, code, msg", [
    (["validate", "recipe=nope"], 2, "available recipes: act_dataset, act_insertion"),
    (["validate", "recipe=act_transfer_cube", "pretrain.max_steps=abc"], 2, "pretrain.max_steps expects int"),
    (["validate", "recipe=act_transfer_cube", "delays=10"], 2, "h + d > P"),
    (["frobnicate"], 2, "unknown command 'frobnicate'"),
    (["evl"], 2, "did you mean eval"),
    (["data", "make"], 2, "unknown data command"),
    (["ls", "extra=1"], 2, "takes no arguments"),
    (["merge"], 2, "needs ckpt=RUN"),
    (["data", "info", "path=/nonexistent/remac_ft_data"], 1, "does not exist"),
])
def test_exit_codes_and_messages(args, code, msg, capsys):
    assert main(args) == code
    err = capsys.readouterr().err
    assert msg in err and err.startswith("error: ")
    assert "Traceback" not in err


def test_debug_env_shows_traceback(capsys, monkeypatch):
    monkeypatch.setenv("REMAC_FT_DEBUG", "1")
    assert main(["data", "info", "path=/nonexistent/remac_ft_data"]) == 1
    assert "Traceback" in capsys.readouterr().err


def test_mujoco_gl_default(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    assert main(["ls"]) == 0
    assert os.environ["MUJOCO_GL"] == "egl"
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    main(["ls"])
    assert os.environ["MUJOCO_GL"] == "osmesa"  # a user's choice is kept


def test_data_generate_and_info_end_to_end(tmp_path, capsys):
    out = tmp_path / "tc"
    # one 400-step transfer-cube episode (~1.5 s of simulation, plus one worker start)
    rc = main(["data", "generate", "task=transfer_cube", "episodes=1", f"out={out}", "seed=0", "workers=1"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "kept 1 of" in printed and " s -> " in printed
    assert (out / "episode_0.hdf5").exists() and (out / "manifest.json").exists()
    with h5py.File(out / "episode_0.hdf5", "r") as f:
        assert f["/action"].shape == (400, 14)
        assert f["/observations/qpos"].shape == (400, 14)
    assert main(["data", "info", f"path={out}"]) == 0
    info = capsys.readouterr().out
    assert "episodes:  1" in info and "(400, 14)" in info and "tried 1, kept 1" in info


@pytest.mark.slow
def test_fit_smoke_end_to_end_prints_table(tmp_path, capsys):
    """`remac-ft fit recipe=... smoke=true`: data -> base -> REMAC -> eval, on a fresh directory."""
    rc = main(["fit", "recipe=act_transfer_cube", "smoke=true", f"run_dir={tmp_path / 'run'}",
               f"data.dir={tmp_path / 'data'}", "logger=none", "eval.delays=0,4", "remac.train.max_steps=4",
               "pretrain.max_steps=6"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "success rate" in out and "| naive |" in out and "| remac |" in out
    for sub in ("base/model.safetensors", "remac/adapter/adapter_config.json", "eval_fit/results.json"):
        assert (tmp_path / "run" / sub).exists(), sub
    # eval.after_fit=false: the finetune retrained (the base kept), no evaluation written
    import shutil
    for sub in ("remac", "eval_fit"):
        shutil.rmtree(tmp_path / "run" / sub)
    rc = main(["fit", "recipe=act_transfer_cube", "smoke=true", f"run_dir={tmp_path / 'run'}",
               f"data.dir={tmp_path / 'data'}", "logger=none", "remac.train.max_steps=4", "eval.after_fit=false"])
    out = capsys.readouterr().out
    assert rc == 0 and "eval.after_fit=false: not evaluated" in out and "success rate" not in out
    assert (tmp_path / "run" / "remac" / "adapter" / "adapter_config.json").exists()
    assert not (tmp_path / "run" / "eval_fit").exists()
