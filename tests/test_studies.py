"""The study engine (remac_ft/studies): a malformed spec is a clear error; `study report`
rewrites the committed results byte-identical from their rows; a tiny study (smoke sizes,
real pretraining, LoRA finetune and MuJoCo evaluation) run by two engines at once runs each
job once; killed mid-way and restarted (on Ray when it is installed) it redoes nothing that
finished and ends with the same evaluations as the local run."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from remac_ft.studies import engine, spec as S
from remac_ft.studies.cli import main as study_main
from remac_ft.studies.executors import LocalExecutor
from remac_ft.studies.report import report
from study_helpers import TINY_HEAD, InProcess

ROOT = Path(__file__).resolve().parents[1]

TINY = "note: a tiny study (smoke sizes)\n" + TINY_HEAD.replace("EXTRA", "") + """\
finetunes:
  lora: [remac.prefix_mask=false, remac.curriculum=false, remac.delta_loss=false]
stages:
  main:
    setup: flow
    seeds: [0]
    eval_seed: test
    cells: [[0, 4], [1, 4]]
    rows:
      - {{method: sync, harness: sync, delays: [0]}}
      - {{method: lora, harness: remac, finetune: lora, sampling: [sampling.init=noise], delays: [0, 1]}}
"""
KEYS = {"base_b0", "flow_lora_s0", "main_sync_s0_d0", "main_lora_s0_d0", "main_lora_s0_d1"}


def _tiny(root: Path, data: Path) -> S.Spec:
    (root / "studies").mkdir(parents=True, exist_ok=True)
    (root / "studies" / "tiny.yaml").write_text(TINY.format(data=data))
    return S.load("tiny", root)


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}


def _engine(root: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "remac_ft.cli", "study", "run", "tiny", "jobs=1", *extra], cwd=root,
                            env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)


def _logged(root: Path) -> list[str]:
    f = root / "runs" / "study" / "study_log" / "tiny.jsonl"
    return [json.loads(x)["key"] for x in f.read_text().splitlines() if x] if f.exists() else []


def _cells(root: Path) -> dict[str, list]:
    return {p.parent.name: json.loads(p.read_text())["cells"] for p in sorted(root.glob("runs/**/eval_tiny/*/results.json"))}


# ----------------------------------------------------------------------------- specs


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("episodes: 1", "episods: 1"), "unknown key 'episods'; did you mean 'episodes'?"),
    (lambda t: t.replace("finetune: lora,", "finetun: lora,"), "unknown key 'finetun'; did you mean 'finetune'?"),
    (lambda t: t.replace("finetune: lora,", "finetune: lorra,"), "unknown finetune 'lorra'; did you mean 'lora'?"),
    (lambda t: t.replace("seeds: [0]", "seeds: [0, 1]"), "setup flow has no base for training seed(s) [1]"),
    (lambda t: t.replace("eval_seed: test", "eval_seed: tset"), "unknown eval_seed role 'tset'; did you mean 'test'?"),
    (lambda t: t.replace("cells: [[0, 4], [1, 4]]", "cells: [0, 4]"), "a list of [d, h] pairs"),
    (lambda t: t.replace("  main:\n", "  main:\n    seeds: [0]\n", 1), "the key 'seeds' appears twice"),
    (lambda t: t.replace("cells: [[0, 4], [1, 4]]", "cells: [[0, 4], [1, 4]"), "not valid YAML"),
])
def test_a_malformed_spec_is_a_clear_error_and_runs_nothing(tmp_path, capsys, edit, message):
    (tmp_path / "studies").mkdir()
    (tmp_path / "studies" / "tiny.yaml").write_text(edit(TINY.format(data=tmp_path / "data")))
    with pytest.raises(S.SpecError, match=re.escape(message)):
        S.load("tiny", tmp_path)
    from remac_ft.cli import main

    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        assert main(["study", "run", "tiny"]) == 2
    finally:
        os.chdir(cwd)
    assert message in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["studies"]  # nothing written


def test_cli_keys_are_checked(tmp_path):
    _tiny(tmp_path, tmp_path / "data")
    for args, msg in ((["stage=mian"], "did you mean main"), (["job=2"], "did you mean jobs"),
                      (["rows=lorra"], "unknown row"), (["executor=spark"], "expected local or ray")):
        with pytest.raises(S.SpecError, match=msg):
            study_main(["run", "tiny", *args], root=tmp_path)


# ----------------------------------------------------------------------------- the committed studies


@pytest.mark.parametrize("name, files", [
    ("method_comparison", ["method_comparison.json", "method_comparison_select.json",
                           "method_comparison_diffusion_select.json"]),
    ("delay_sensitive", ["delay_sensitive.json"]),
    ("kinetix", ["kinetix.json"]),
    ("remac_study", sorted(p.name for p in (ROOT / "benchmarks" / "results").glob("study_*.json"))
     + sorted(p.name for p in (ROOT / "benchmarks" / "results").glob("study_*.md")) + ["method_comparison.json"]),
])
def test_study_report_rewrites_the_committed_results_byte_identical(tmp_path, name, files, capsys):
    """A fresh checkout (no runs/): every row is rebuilt from the committed rows and pooled again."""
    res = tmp_path / "benchmarks" / "results"
    res.mkdir(parents=True)
    for f in files:
        # the rows really are rebuilt: the copy lacks every mean row (pooled again from the per-h rows)
        src = ROOT / "benchmarks" / "results" / f
        if f.endswith(".md"):  # rebuilt from the study's json
            continue
        data = json.loads(src.read_text())
        if name == "remac_study":  # the header comes from the spec, the cells from the committed rows
            if f.startswith("study_"):
                data["note"] = "stale"
        elif name == "kinetix":  # every row is rebuilt from the experts' and policies' sections
            data["rows"], data["projection"] = [], {}
        else:  # the study's own mean rows; another study's rows in the shared file are its to pool
            own = set(S.load(name, ROOT).stages)
            data["rows"] = [r for r in data["rows"] if r["h"] != "mean" or ("stage" in r and r["stage"] not in own)]
        (res / f).write_text(json.dumps(data, indent=1))
    spec = S.load(name, tmp_path)  # the repository's spec (studies/ of the package)
    assert sum(len(report(spec, tmp_path, s)) for s in spec.stages) > 100  # rows rebuilt from the copy
    assert study_main(["report", name], root=tmp_path) == 0
    for f in files:
        assert (res / f).read_bytes() == (ROOT / "benchmarks" / "results" / f).read_bytes(), f
    assert capsys.readouterr().out.strip()  # the tables (or the projection) printed


# ----------------------------------------------------------------------------- a tiny study, end to end


@pytest.fixture(scope="module")
def interrupted(tc_demos, tmp_path_factory):
    """The tiny study started by two engines at once on one root, both killed (SIGKILL, the
    whole process group: the engine and its pool) after two jobs finished, then restarted."""
    root = tmp_path_factory.mktemp("study")
    spec = _tiny(root, tc_demos)
    engines = [_engine(root), _engine(root)]
    t0 = time.time()
    while len(_logged(root)) < 2 and all(p.poll() is None for p in engines) and time.time() - t0 < 400:
        time.sleep(0.2)
    for p in engines:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
    before = _logged(root)
    claims = sorted(p.stem for p in (root / "runs" / "study" / "claims").glob("*.claim"))  # the killed jobs'
    out = engine.run(spec, root, InProcess(), log=lambda *_: None, poll_s=0.5)  # the restart, in this process
    return root, spec, before, claims, out


@pytest.mark.slow
def test_killed_two_engines_restart_and_no_job_runs_twice(interrupted):
    root, spec, before, claims, out = interrupted
    assert 2 <= len(before) < len(KEYS) and "base_b0" in before, before
    assert out.failed == {} and set(before) <= set(out.skipped)
    assert not set(out.ran) & set(out.skipped)  # nothing that finished ran again
    assert sorted(out.ran + out.skipped) == sorted(KEYS)
    assert set(claims) <= set(out.ran) | set(out.skipped)  # the killed engines' claims (dead pids) were taken over
    logged = _logged(root)
    assert len(logged) == len(set(logged)) and set(out.ran) <= set(logged)  # every job once, across all engines
    assert not list((root / "runs" / "study" / "claims").glob("*.claim"))
    from remac_ft.studies.report import report

    rows = report(spec, root, "main")
    assert {(r["method"], r["d"], r["h"]) for r in rows} == {("sync", 0, 4), ("lora", 0, 4), ("lora", 1, 4),
                                                              ("lora", 0, "mean"), ("lora", 1, "mean"),
                                                              ("sync", 0, "mean")}
    assert json.loads((root / "results" / "tiny.json").read_text())["rows"] == sorted(
        rows, key=lambda r: (r["method"], str(r["d"]).zfill(4), str(r["h"]).zfill(4)))
    again = engine.run(spec, root, LocalExecutor(1), log=lambda *_: None)  # done is done
    assert again.ran == [] and sorted(again.skipped) == sorted(KEYS)
    st = engine.status(spec, root)["main"]
    assert st["done"] == len(KEYS) and st["missing"] == [] and st["running"] == []


@pytest.mark.slow
def test_ray_and_local_executors_give_identical_results(interrupted, tmp_path):
    """The evaluations rerun as Ray tasks (a local instance, ray.init(num_cpus=2)) on the same
    checkpoints: the same cells as the local pool's, bit for bit."""
    ray = pytest.importorskip("ray")
    from remac_ft.studies.executors import RayExecutor

    root = interrupted[0]
    shutil.copytree(root / "runs", tmp_path / "runs", symlinks=True)
    for d in tmp_path.glob("runs/**/eval_tiny"):
        shutil.rmtree(d)
    spec = _tiny(tmp_path, interrupted[1].bases["b0"].overrides[1].split("=", 1)[1])
    st = engine.status(spec, tmp_path)["main"]  # the CPU time left, from the finished evaluations' wall times
    walls = [json.loads(x)["wall_s"] for x in (tmp_path / "runs" / "study" / "study_log" / "tiny.jsonl").read_text()
             .splitlines() if json.loads(x)["kind"] == "eval"]
    assert len(st["missing"]) == 3 and st["jobs_without_estimate"] == 0
    assert st["cpu_s_left"] == pytest.approx(3 * sum(walls) / len(walls)) and st["cpu_s_left"] > 0
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        out = engine.run(spec, tmp_path, RayExecutor(jobs=2), log=lambda *_: None, poll_s=0.5)
    finally:
        ray.shutdown()
    assert out.failed == {} and sorted(out.ran) == sorted(k for k in KEYS if k.startswith("main_"))
    assert _cells(tmp_path) == _cells(root) and len(_cells(root)) >= 3


def test_every_committed_spec_loads_and_uses_merges_the_shared_sections(tmp_path):
    names = S.available(ROOT)
    assert {"method_comparison", "delay_sensitive", "remac_study", "kinetix", "peers"} <= set(names)
    for n in names:
        assert S.load(n, ROOT).stages
    peers, mc = S.load("peers", ROOT), S.load("method_comparison", ROOT)
    assert peers.setups == mc.setups and peers.bases == mc.bases  # taken from the spec it uses
    assert peers.finetunes["lora"] == mc.finetunes["lora"] and "a2c2" in peers.finetunes
    # the `auto` row is auto's recorded choice under its own name: the same keys as that row
    choice = json.loads((ROOT / "benchmarks/results/peers_select.json").read_text())["choice"]
    rows = {r.method: r for r in peers.stages["flow_peers"].rows}
    keys = lambda r: (r.harness, r.finetune, r.sampling, r.delays)  # noqa: E731
    assert keys(rows["auto"]) == keys(rows[choice]), f"peers.yaml's auto row is not {choice}'s"
    (tmp_path / "studies").mkdir()
    (tmp_path / "studies" / "a.yaml").write_text("uses: b\nstages: {}\n")
    (tmp_path / "studies" / "b.yaml").write_text("uses: a\nstages: {}\n")
    with pytest.raises(S.SpecError, match="is a cycle"):
        S.load("a", tmp_path)


def test_a_failed_job_blocks_what_needs_it_and_the_run_ends(tmp_path):
    """A base whose pretraining fails (a bad override): its finetune and evaluations are not run,
    the run ends (no endless wait) and says why, and no claim is left behind."""
    (tmp_path / "studies").mkdir()
    (tmp_path / "studies" / "tiny.yaml").write_text(
        TINY.format(data=tmp_path / "data").replace("pretrain.max_steps=3,", "pretrain.max_steps=abc,"))
    spec = S.load("tiny", tmp_path)
    out = engine.run(spec, tmp_path, InProcess(), log=lambda *_: None, poll_s=0.01)
    assert out.ran == [] and set(out.failed) == KEYS
    assert "pretrain.max_steps" in out.failed["base_b0"]
    assert out.failed["flow_lora_s0"] == "not run: it needs base_b0, which failed"
    assert not list((tmp_path / "runs" / "study" / "claims").glob("*.claim"))
