"""Pretrain -> REMAC finetune -> merge on real (tiny) demonstrations, resume, and DDP."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from remac_ft.checkpoint import CheckpointError, load_policy
from remac_ft.config.loader import load_config
from remac_ft.data.generate import GenerateSpec, generate
from remac_ft.remac.export import load_remac
from remac_ft.remac.fit import run_finetune
from remac_ft.remac.merge import run_merge
from remac_ft.training.pretrain import run_pretrain


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("fitdata") / "tc"
    generate(GenerateSpec(task="transfer_cube", episodes=2, seed=0, workers=1), out, progress=False)
    return out


def cfg_for(demos, run_dir, *extra, recipe="flow_transfer_cube"):
    return load_config([f"recipe={recipe}", "smoke=true", f"data.dir={demos}", f"run_dir={run_dir}",
                        "logger=none", "data.episodes=2", *extra], command="fit")


@pytest.fixture(scope="module")
def flow_run(demos, tmp_path_factory):
    run = tmp_path_factory.mktemp("flowrun")
    cfg = cfg_for(demos, run, "pretrain.max_steps=6", "remac.train.max_steps=4")
    run_pretrain(cfg)
    run_finetune(cfg)
    return run, cfg


def test_fit_outputs_and_merge_matches(flow_run, tmp_path):
    run, cfg = flow_run
    remac_cfg = json.loads((run / "remac" / "config.json").read_text())
    assert remac_cfg["kind"] == "remac" and remac_cfg["metrics"]["steps"] == 4
    assert 0 < remac_cfg["metrics"]["trainable_fraction"] < 0.5
    assert (run / "remac" / "adapter" / "adapter_model.safetensors").exists()
    assert (run / "remac" / "recipe.yaml").exists() and (run / "base" / "stats.safetensors").exists()
    cfg.ckpt, cfg.out = str(run), str(tmp_path / "merged")
    out = run_merge(cfg)
    weights = load_file(str(out / "model.safetensors"))
    assert not any("lora" in k for k in weights)  # a plain checkpoint of the original class
    base_weights = load_file(str(run / "base" / "model.safetensors"))
    assert weights.keys() == base_weights.keys()
    assert any(not torch.equal(weights[k], base_weights[k]) for k in weights)  # LoRA folded in
    merged_cfg = json.loads((out / "config.json").read_text())
    assert merged_cfg["policy_type"] == "flow" and merged_cfg["merge_max_abs_diff"] <= 1e-5
    # both reloaded from disk, not the difference merge computed in memory: the written
    # checkpoint samples and predicts what the written adapter does, and not what the base does
    from remac_ft.remac.lora import adapted_policy
    from remac_ft.remac.merge import policy_outputs, probe_batch

    merged_p, _, _ = load_policy(out)
    adapted = adapted_policy(load_remac(run / "remac")[0])
    base_p, _, _ = load_policy(run / "base")
    probe = probe_batch(merged_p, seed=5)
    chunk_a, pred_a, noise = policy_outputs(adapted, probe)
    chunk_m, pred_m, _ = policy_outputs(merged_p, probe, noise)
    chunk_b, pred_b, _ = policy_outputs(base_p, probe, noise)
    assert (chunk_a - chunk_m).abs().max() <= 1e-5 and (pred_a - pred_m).abs().max() <= 1e-5
    assert (pred_b - pred_m).abs().max() > 1e-4
    # loads with peft unavailable
    code = ("import sys; sys.modules['peft'] = None\n"
            "from remac_ft.checkpoint import load_policy\n"
            f"p, s, c = load_policy({str(out)!r}); print(type(p).__name__)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "FlowPolicy"


def test_merge_refuses_a_base_that_does_not_match(flow_run, tmp_path):
    import shutil

    run, cfg = flow_run
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    sd = load_file(str(copy / "base" / "model.safetensors"))
    k = next(iter(sd))
    sd[k] = sd[k] + 0.01
    save_file(sd, str(copy / "base" / "model.safetensors"))
    with pytest.raises(CheckpointError, match="base does not match"):
        load_remac(copy / "remac")
    cfg.ckpt, cfg.out = str(copy), str(tmp_path / "m")
    with pytest.raises(CheckpointError, match="fingerprint"):
        run_merge(cfg)
    assert not (tmp_path / "m").exists()  # nothing half-written


def test_ttrtc_finetune_merges_and_runs_in_the_harness(flow_run, demos, tmp_path):
    """remac.method=ttrtc -> RUN/ttrtc beside RUN/remac; merge -> RUN/merged_ttrtc; eval `ttrtc`."""
    import shutil

    from remac_ft.execution.evaluate import run_eval
    from remac_ft.runs import load_run

    run, _ = flow_run
    shutil.copytree(run / "base", tmp_path / "base")
    shutil.copytree(run / "remac", tmp_path / "remac")
    cfg = cfg_for(demos, tmp_path, "remac.train.max_steps=3", "remac.method=ttrtc")
    out = run_finetune(cfg)
    assert out == tmp_path / "ttrtc" and (tmp_path / "lightning_ttrtc").is_dir()
    saved = json.loads((out / "config.json").read_text())
    assert saved["remac"]["method"] == "ttrtc" and saved["metrics"]["steps"] == 3
    assert saved["remac"]["prefix_time"] == "clean"  # what the finetune used, not the key's default
    loaded = load_run(tmp_path)
    assert loaded.remac is not None and loaded.ttrtc is not None
    assert loaded.ttrtc[0].config.prefix_time == "clean" and loaded.remac[0].config.prefix_time == "chunk"
    cfg.ckpt, cfg.out = str(out), None
    merged = run_merge(cfg)
    assert merged == tmp_path / "merged_ttrtc"
    assert json.loads((merged / "config.json").read_text())["policy"]["prefix_time"] == "clean"
    assert load_run(merged).ttrtc is not None
    ecfg = load_config([f"ckpt={tmp_path}", "smoke=true", "methods=naive,ttrtc,remac", "delays=1",
                        "horizons=4", f"out={tmp_path / 'eval'}", "task.episode_len=60"], command="eval")
    res = run_eval(ecfg)
    assert [c["method"] for c in res["cells"]] == ["naive", "ttrtc", "remac"]
    assert res["policies"]["ttrtc"] == "flow" and all(c["episodes"] == 2 for c in res["cells"])


def test_pretrain_resumes_from_last_checkpoint(demos, tmp_path):
    cfg = cfg_for(demos, tmp_path, "pretrain.max_steps=4", "pretrain.val_every=2", recipe="act_transfer_cube")
    run_pretrain(cfg)
    first = json.loads((tmp_path / "base" / "config.json").read_text())["train_stats"]["steps"]
    assert first == 4 and (tmp_path / "lightning_pretrain" / "last.ckpt").exists()
    cfg2 = cfg_for(demos, tmp_path, "pretrain.max_steps=6", "pretrain.val_every=2", "resume=true",
                   recipe="act_transfer_cube")
    run_pretrain(cfg2)
    ckpt = torch.load(tmp_path / "lightning_pretrain" / "last.ckpt", weights_only=False, map_location="cpu")
    assert ckpt["global_step"] == 6  # continued from step 4, not restarted
    policy, _, _ = load_policy(tmp_path / "base")
    assert policy.policy_type == "act"


DDP_SCRIPT = textwrap.dedent("""
    import sys
    from remac_ft.config.loader import load_config
    from remac_ft.remac.fit import run_finetune
    cfg = load_config(sys.argv[1:], command="fit")
    run_finetune(cfg)
""")


@pytest.mark.slow
def test_ddp_two_cpu_processes_end_with_identical_lora(flow_run, demos, tmp_path):
    run, _ = flow_run
    import shutil

    shutil.copytree(run / "base", tmp_path / "base")
    script = tmp_path / "ddp_fit.py"
    script.write_text(DDP_SCRIPT)
    args = ["recipe=flow_transfer_cube", "smoke=true", f"data.dir={demos}", f"run_dir={tmp_path}", "logger=none",
            "data.episodes=2", "remac.train.max_steps=3", "trainer.devices=2", "trainer.strategy=ddp"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PL_DISABLE_FORK": "1"}
    res = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=300,
                         env=env, cwd=str(Path(__file__).parents[1]))
    assert res.returncode == 0, res.stderr[-3000:]
    metrics = json.loads((tmp_path / "remac" / "config.json").read_text())["metrics"]
    assert metrics["world_size"] == 2
    sums = metrics["rank_checksums"]
    assert len(sums) == 2 and sums[0] == sums[1]
