"""Kinetix experts and demonstrations as study jobs (spec section ``kinetix:``): a malformed
pipeline is a clear error; a base on a pipeline waits for its demonstrations, which wait for
an expert a seed; a tiny study (smoke sizes on h17_unicycle: two PPO experts of 64 steps, two
demonstrations, a 2-step base, one evaluation) runs through the engine, continues an expert
that was interrupted instead of restarting it, redoes nothing when run again, and a
demonstrations job resumes a recording that lost an episode."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from remac_ft.studies import cells as C, engine, graph as G, spec as S
from study_helpers import InProcess

SPEC = """\
note: a tiny Kinetix study (smoke sizes)
runs: runs/study
episodes: 1
num_envs: 1
kinetix:
  h17: {recipe: flow_kinetix_h17_unicycle, overrides: [smoke=true], expert_seeds: [0, 1], expert_steps: 64,
        experts_dir: runs/experts/h17, data_dir: data/h17, episodes: 2}
bases:
  b0: {recipe: flow_kinetix_h17_unicycle, seed: 0, run_dir: runs/b0, kinetix: h17,
       overrides: [smoke=true, logger=none, pretrain.max_steps=2, pretrain.val_every=2]}
stages:
  main:
    eval_seed: test
    evals:
      - {run: b0, method: naive, delay: 1, horizons: [4], overrides: [task.episode_len=20]}
"""
KEYS = ["expert_h17_s0", "expert_h17_s1", "demos_h17", "base_b0", "main_b0_naive_d1_h4"]


def _write(root: Path, text: str = SPEC) -> S.Spec:
    (root / "studies").mkdir(parents=True, exist_ok=True)
    (root / "studies" / "tiny.yaml").write_text(text)
    return S.load("tiny", root)


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("expert_steps: 64", "expert_step: 64"), "unknown key 'expert_step'; did you mean 'expert_steps'?"),
    (lambda t: t.replace("kinetix: h17,", "kinetix: h71,"), "unknown kinetix pipeline 'h71'; did you mean 'h17'?"),
    (lambda t: t.replace("expert_seeds: [0, 1]", "expert_seeds: []"), "list at least one expert seed"),
    (lambda t: t.replace("logger=none,", "logger=none, data.dir=x,"), "data.dir=x is set by kinetix.h17"),
    (lambda t: t.replace("kinetix:\n", "kinetics:\n"), "unknown key 'kinetics'; did you mean 'kinetix'?"),
])
def test_a_malformed_kinetix_pipeline_is_a_clear_error(tmp_path, edit, message):
    with pytest.raises(S.SpecError, match=re.escape(message)):
        _write(tmp_path, edit(SPEC))


def test_the_pipeline_is_jobs_and_the_base_reads_its_demonstrations(tmp_path):
    spec = _write(tmp_path)
    jobs = {j.key: j for j in G.all_jobs(spec)}
    assert list(jobs) == KEYS
    assert jobs["demos_h17"].deps == ("expert_h17_s0", "expert_h17_s1")
    assert jobs["base_b0"].deps == ("demos_h17",) and jobs[KEYS[-1]].deps == ("base_b0",)
    root = tmp_path.resolve()
    for k in KEYS[:3]:
        p = G.command_args(spec, tmp_path, jobs[k])
        cfg = C.job_config(tuple(p["args"]))
        assert p["kind"] == jobs[k].kind and cfg.kinetix.expert_seeds == [0, 1] and cfg.kinetix.expert_steps == 64
        assert cfg.kinetix.experts_dir == str(root / "runs/experts/h17") and cfg.data.dir == str(root / "data/h17")
    base = C.job_config(tuple(G.command_args(spec, tmp_path, jobs["base_b0"])["args"]))
    assert base.data.dir == str(root / "data/h17") and base.data.episodes == 2  # what the demos job records
    assert G.command_args(spec, tmp_path, jobs["expert_h17_s1"])["seed"] == 1
    assert not any(C.is_done(spec, tmp_path, j) for j in jobs.values())


def test_a_tiny_kinetix_study_runs_resumes_and_skips_what_is_done(tmp_path):
    pytest.importorskip("kinetix", reason='needs the kinetix extra: pip install -e ".[kinetix]"')
    from remac_ft.kinetix import pipeline
    from remac_ft.studies.executors import run_payload

    spec = _write(tmp_path)
    jobs = {j.key: j for j in G.all_jobs(spec)}
    expert = G.command_args(spec, tmp_path, jobs["expert_h17_s0"])
    # an expert interrupted half-way (1 of its 2 updates of 2 envs x 16 steps)
    half = C.job_config(tuple(expert["args"] + ["kinetix.expert_steps=32"]))
    d0 = pipeline.train_expert(half, 0)
    first = d0 / "policies" / "update_000001.safetensors"
    stamp = first.stat().st_mtime_ns
    assert not C.is_done(spec, tmp_path, jobs["expert_h17_s0"])

    out = engine.run(spec, tmp_path, InProcess(), log=lambda *_: None, poll_s=0.01)
    assert out.failed == {} and out.ran == KEYS
    assert first.stat().st_mtime_ns == stamp  # continued from its checkpoint, not restarted
    assert sorted(p.name for p in (d0 / "policies").iterdir()) == ["update_000001.safetensors", "update_000002.safetensors"]
    assert [json.loads(x)["update"] for x in (d0 / "metrics.jsonl").read_text().splitlines()] == [1, 2]
    data = tmp_path / "data" / "h17"
    assert sorted(p.name for p in data.glob("episode_*.hdf5")) == ["episode_0.hdf5", "episode_1.hdf5"]
    assert {json.loads((data / "manifest.json").read_text())["checkpoints"][i]["expert_seed"] for i in (0, 2)} == {0, 1}
    assert (tmp_path / "runs" / "b0" / "base" / "config.json").exists()
    assert (tmp_path / "runs" / "b0" / "eval_ds" / "main_naive_d1_h4" / "results.json").exists()

    again = engine.run(spec, tmp_path, InProcess(), log=lambda *_: None, poll_s=0.01)
    assert again.ran == [] and sorted(again.skipped) == sorted(KEYS)

    kept = (data / "episode_0.hdf5").stat().st_mtime_ns
    (data / "episode_1.hdf5").unlink()  # a recording that lost an episode
    assert not C.is_done(spec, tmp_path, jobs["demos_h17"])
    run_payload(G.command_args(spec, tmp_path, jobs["demos_h17"]))
    assert C.is_done(spec, tmp_path, jobs["demos_h17"]) and (data / "episode_0.hdf5").stat().st_mtime_ns == kept


def test_an_eval_folder_made_with_other_settings_is_refused_not_counted(tmp_path):
    """RUN/eval_ds/<stage>_<eval> is named by stage and cell, not by spec: an evaluation another
    spec's stage of the same name made there on validation seeds must not count as this test-seed one."""
    spec = _write(tmp_path)
    job = {j.key: j for j in G.all_jobs(spec)}[KEYS[-1]]
    f = G.eval_dir(spec, tmp_path, "main", job.ev) / "results.json"
    f.parent.mkdir(parents=True)
    res = {"methods": ["naive"], "delays": [1], "config": {"seed": S.EVAL_SEEDS["test"], "episodes": 1}, "cells": []}
    f.write_text(json.dumps(res))
    assert C.is_done(spec, tmp_path, job)  # the stage's own settings: done
    res["config"]["seed"] = S.EVAL_SEEDS["validation"]
    f.write_text(json.dumps(res))
    with pytest.raises(S.SpecError, match="made with other settings.*rename this stage or move that folder away"):
        C.is_done(spec, tmp_path, job)
