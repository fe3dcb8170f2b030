"""benchmarks/method_comparison.py: a stage's policy decides its bases, finetune folders and
claims; a stage with nothing measured leaves the committed results alone."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _load():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location("method_comparison_t", ROOT / "benchmarks" / "method_comparison.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


mc = _load()


def test_flow_and_diffusion_stages_use_their_own_bases_and_finetunes():
    flow, diff = mc.STAGES["flow_dyn"].setup, mc.STAGES["diffusion_dyn"].setup
    assert flow.policy == "flow" and diff.policy == "diffusion"
    assert mc.BASES[diff.base_key(1)].recipe == "diffusion_transfer_cube_dyn"
    assert mc.BASES[diff.base_key(1)].seed == 1
    for seed in (0, 1, 2):
        assert mc.base_run(flow, seed) != mc.base_run(diff, seed)
        assert mc.finetune_run(flow, "best_anneal", seed) != mc.finetune_run(diff, "best_anneal", seed)


def test_finetune_claims_of_two_policies_do_not_collide(tmp_path, monkeypatch):
    monkeypatch.setattr(mc, "ROOT", tmp_path)
    job = mc.Job("finetune", 0, "best_anneal")
    a = mc._claim("flow_dyn", job)
    b = mc._claim("diffusion_dyn", job)  # the same finetune name, the other policy: its own claim
    assert a is not None and b is not None and a != b
    assert mc._claim("flow_dyn", job) is None  # held by this (live) process


def test_every_diffusion_row_is_cut_only_where_documented():
    st = mc.STAGES["diffusion_dyn"]
    rows = {r.method: r for r in st.rows}
    assert {"sync", "naive", "te", "rtc", "bid", "lora", "ttrtc", "remac", "remac_best", "remac_flow_best",
            "remac_flow_best+rtc"} <= set(rows)
    # remac_flow_best: every valid h on seeds 0 and 1, not run on seed 2; ttrtc: h = d on seed 1
    assert mc.horizons(st, 2, rows["remac_flow_best"], 1) == [2, 3, 4, 5, 6]
    assert mc.horizons(st, 2, rows["remac_flow_best"], 2) == []
    # diffusion's own preset: lora's finetune; every h on seed 0, on seeds 1-2 every h at d = 0, else h = d
    assert rows["remac_best"].finetune == rows["lora"].finetune == "lora"
    assert mc.horizons(st, 0, rows["remac_best"], 2) == list(range(1, 9))
    assert mc.horizons(st, 2, rows["remac_best"], 2) == [2]
    assert mc.horizons(st, 2, rows["remac_best"], 0) == [2, 3, 4, 5, 6]
    assert mc.horizons(st, 0, rows["ttrtc"], 1) == []  # d0_seeds is the exception, not the rule
    assert mc.horizons(st, 2, rows["ttrtc"], 0) == [2, 3, 4, 5, 6]
    assert mc.horizons(st, 2, rows["ttrtc"], 1) == [2]
    assert mc.horizons(st, 3, rows["naive"], 1) == [3, 4, 5]
    assert mc.horizons(st, 3, rows["naive"], 2) == [3]
    assert mc.horizons(st, 3, rows["bid"], 1) == []
    # a row's jobs exist only for its seeds: no finetune of the paper's REMAC beyond seed 0; lora's
    # finetune on every seed (remac_best's)
    fts = [j for j in mc.jobs("diffusion_dyn") if j.kind == "finetune"]
    assert {j.seed for j in fts if j.finetune == "paper"} == {0}
    assert {j.seed for j in fts if j.finetune == "lora"} == {0, 1, 2}


def test_report_with_nothing_measured_writes_nothing(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(mc, "ROOT", tmp_path)  # where the validation stage would write its own file
    monkeypatch.setattr(mc, "collect", lambda name: [])
    monkeypatch.setattr(mc, "merge_rows", lambda *a, **k: calls.append(a))
    for name in mc.STAGES:
        assert mc.report(name) == []
    assert calls == [] and not list(tmp_path.rglob("*.json"))


def test_a_fresh_machine_resumes_from_the_committed_rows(tmp_path, monkeypatch):
    """With no runs/ at all, the cells the committed file records count as done, pool into the
    same rows again, and no finetune is scheduled for them."""
    monkeypatch.setattr(mc, "ROOT", tmp_path)
    st = mc.STAGES["diffusion_dyn"]
    row = next(r for r in st.rows if r.method == "remac_best")
    cells = [(0, {"episodes": 100, "successes": 79, "success_rate": 0.79}),
             (1, {"episodes": 100, "successes": 70, "success_rate": 0.70})]
    rec = {**mc.pooled_row(cells, task="transfer_cube_moving", variant=mc.VARIANT, policy="diffusion",
                           method="remac_best", d=4, h=4),
           "eval_seed": st.eval_seed, "harness": row.harness, "stage": "diffusion_dyn"}
    other = {**rec, "d": 3, "h": 3, "eval_seed": mc.VALIDATION_EVAL_SEED}  # other episodes: not this stage's
    path = mc.results_path("diffusion_dyn")
    path.parent.mkdir(parents=True)
    path.write_text(mc.json.dumps({"command": "", "rows": [rec, other]}))
    cell = mc.find_cell(st, row, 1, 4, 4)
    assert cell["successes"] == 70 and cell["method"] == "remac"
    assert mc.find_cell(st, row, 2, 4, 4) is None
    assert mc.find_cell(st, row, 1, 3, 3) is None
    assert mc.find_cell(mc.STAGES["flow_dyn"], row, 1, 4, 4) is None  # the row is diffusion_dyn's, not flow_dyn's
    assert mc.is_done("diffusion_dyn", mc.Job("eval", 0, row=row, d=4))
    rebuilt = [r for r in mc.collect("diffusion_dyn") if r["method"] == "remac_best" and r["d"] == 4 and r["h"] == 4]
    assert rebuilt[0]["success"] == rec["success"] and rebuilt[0]["seeds"] == [0, 1]


def test_the_shipped_task_stage_is_keyed_and_sized_by_its_own_setup(tmp_path, monkeypatch):
    """flow_tc runs on the shipped recipe (P = 16, no execution noise, no variant data) and its
    rows are the plain task's: a cell of the variant's setup is not one of its cells."""
    st = mc.STAGES["flow_tc"]
    assert st.setup.chunk == 16 and st.setup.noise == 0.0 and st.setup.data == ()
    assert mc.BASES[st.setup.base_key(0)].recipe == "flow_transfer_cube"
    assert mc.horizons(st, 4) == [4, 8, 12]  # h = 12 is valid at d = 4 only because P = 16
    assert mc.horizons(mc.STAGES["flow_dyn"], 4) == [4]
    monkeypatch.setattr(mc, "ROOT", tmp_path)
    row = next(r for r in st.rows if r.method == "remac_best")
    run = mc.finetune_run(st.setup, "best_anneal", 0) / "eval_mc" / "x"
    run.mkdir(parents=True)
    cfg = {"episodes": 100, "seed": st.eval_seed, "stop_on_success": True, "init": "noise"}
    cell = {"method": "remac", "delay": 2, "horizon": 8, "episodes": 100, "successes": 90, "success_rate": 0.9}
    (run / "results.json").write_text(mc.json.dumps({"config": {**cfg, "action_noise_std": 0.02}, "cells": [cell]}))
    assert mc.find_cell(st, row, 0, 2, 8) is None  # evaluated with the variant's noise: not this setup's cell
    (run / "results.json").write_text(mc.json.dumps({"config": {**cfg, "action_noise_std": 0.0}, "cells": [cell]}))
    mc._CACHE.clear()
    assert mc.find_cell(st, row, 0, 2, 8)["successes"] == 90
    rows = [r for r in mc.collect("flow_tc") if r["method"] == "remac_best"]
    assert rows and all(r["task"] == "transfer_cube" and r["variant"] == "standard" for r in rows)
