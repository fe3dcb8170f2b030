"""studies/method_comparison.yaml on the study engine: a stage's policy decides its bases,
finetune folders and claims; the CPU budget's cuts are where the spec says; a stage with nothing
measured leaves the committed results alone; a fresh machine resumes from the committed rows."""

from __future__ import annotations

import json

from remac_ft.studies import cells as C, graph as G, report as R
from remac_ft.studies.claims import Claims
from remac_ft.studies.engine import claims_for
from remac_ft.studies.rows import pooled_row
from remac_ft.studies.spec import VALIDATION_EVAL_SEED, load

mc = load("method_comparison")


def _row(stage, method):
    return next(r for r in mc.stages[stage].rows if r.method == method)


def test_flow_and_diffusion_stages_use_their_own_bases_and_finetunes(tmp_path):
    flow, diff = mc.setups[mc.stages["flow_dyn"].setup], mc.setups[mc.stages["diffusion_dyn"].setup]
    assert flow.policy == "flow" and diff.policy == "diffusion"
    assert mc.bases[diff.base_of(1)].recipe == "diffusion_transfer_cube_dyn" and mc.bases[diff.base_of(1)].seed == 1
    for seed in (0, 1, 2):
        assert G.base_run(mc, tmp_path, flow.base_of(seed)) != G.base_run(mc, tmp_path, diff.base_of(seed))
        assert (G.finetune_run(mc, tmp_path, "flow", "best_anneal", seed)
                != G.finetune_run(mc, tmp_path, "diffusion", "best_anneal", seed))


def test_finetune_claims_of_two_policies_do_not_collide(tmp_path):
    fts = {j.key for s in ("flow_dyn", "diffusion_dyn") for j in G.stage_jobs(mc, s) if j.kind == "finetune"
           and j.finetune == "best_anneal" and j.seed == 0}
    assert len(fts) == 2  # the same finetune name, the other policy: its own job and claim
    claims = claims_for(mc, tmp_path)
    assert all(claims.take(k) for k in fts)
    assert not Claims(claims.folder).take(sorted(fts)[0])  # held by this (live) process
    claims.release_all()
    # the finetune is shared by the stages of one setup (select and flow_dyn train best_anneal once)
    sel = {j.key for j in G.stage_jobs(mc, "select") if j.kind == "finetune"}
    assert sel & {j.key for j in G.stage_jobs(mc, "flow_dyn") if j.kind == "finetune"}


def test_every_diffusion_row_is_cut_only_where_documented():
    st = mc.stages["diffusion_dyn"]
    rows = {r.method: r for r in st.rows}
    assert {"sync", "naive", "te", "rtc", "bid", "lora", "ttrtc", "remac", "remac_best", "remac_flow_best",
            "remac_flow_best+rtc"} <= set(rows)
    h = lambda d, m, s: G.horizons(mc, st, d, rows[m], s)  # noqa: E731
    assert h(2, "remac_flow_best", 1) == [2, 3, 4, 5, 6] and h(2, "remac_flow_best", 2) == []
    # diffusion's own preset: lora's finetune; every h on seed 0, on seeds 1-2 every h at d = 0, else h = d
    assert rows["remac_best"].finetune == rows["lora"].finetune == "lora"
    assert h(0, "remac_best", 2) == list(range(1, 9)) and h(2, "remac_best", 2) == [2]
    assert h(2, "remac_best", 0) == [2, 3, 4, 5, 6]
    assert h(0, "ttrtc", 1) == []  # d0_seeds is the exception, not the rule
    assert h(2, "ttrtc", 0) == [2, 3, 4, 5, 6] and h(2, "ttrtc", 1) == [2]
    assert h(3, "naive", 1) == [3, 4, 5] and h(3, "naive", 2) == [3] and h(3, "bid", 1) == []
    fts = [j for j in G.stage_jobs(mc, "diffusion_dyn") if j.kind == "finetune"]
    assert {j.seed for j in fts if j.finetune == "paper"} == {0}
    assert {j.seed for j in fts if j.finetune == "lora"} == {0, 1, 2}
    # every job after the jobs it needs
    seen: set[str] = set()
    for j in G.stage_jobs(mc, "diffusion_dyn"):
        assert set(j.deps) <= seen, j.key
        seen.add(j.key)


def test_report_with_nothing_measured_writes_nothing(tmp_path):
    for name in mc.stages:
        assert R.report(mc, tmp_path, name) == []
    assert not list(tmp_path.rglob("*.json"))


def test_a_fresh_machine_resumes_from_the_committed_rows(tmp_path):
    """With no runs/ at all, the cells the committed file records count as done, pool into the
    same rows again, and no finetune is scheduled for them."""
    from remac_ft.studies.engine import needed

    st = mc.stages["diffusion_dyn"]
    setup = mc.setups[st.setup]
    row = _row("diffusion_dyn", "remac_best")
    cells = [(0, {"episodes": 100, "successes": 79, "success_rate": 0.79}),
             (1, {"episodes": 100, "successes": 70, "success_rate": 0.70})]
    rec = {**pooled_row(cells, task=setup.task, variant=setup.variant, policy="diffusion", method="remac_best",
                        d=4, h=4), "eval_seed": st.eval_seed, "harness": row.harness, "stage": "diffusion_dyn"}
    other = {**rec, "d": 3, "h": 3, "eval_seed": VALIDATION_EVAL_SEED}  # other episodes: not this stage's
    path = C.results_path(mc, tmp_path, st)
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({"command": "", "rows": [rec, other]}))
    cell = C.find_cell(mc, tmp_path, st, row, 1, 4, 4)
    assert cell["successes"] == 70 and cell["method"] == "remac"
    assert C.find_cell(mc, tmp_path, st, row, 2, 4, 4) is None
    assert C.find_cell(mc, tmp_path, st, row, 1, 3, 3) is None
    assert C.find_cell(mc, tmp_path, mc.stages["flow_dyn"], row, 1, 4, 4) is None  # diffusion_dyn's, not flow_dyn's
    ev = next(j for j in G.stage_jobs(mc, "diffusion_dyn") if j.key == "diffusion_dyn_remac_best_s0_d4")
    assert C.is_done(mc, tmp_path, ev)
    todo, _ = needed(mc, tmp_path, [j for j in G.stage_jobs(mc, "diffusion_dyn") if j.seed == 0])
    assert ev.key not in {j.key for j in todo}
    rebuilt = [r for r in R.collect(mc, tmp_path, "diffusion_dyn") if r["method"] == "remac_best" and r["d"] == 4
               and r["h"] == 4]
    assert rebuilt[0]["success"] == rec["success"] and rebuilt[0]["seeds"] == [0, 1]


def test_the_shipped_task_stage_is_keyed_and_sized_by_its_own_setup(tmp_path):
    """flow_tc runs on the shipped recipe (P = 16, no execution noise, no variant data) and its
    rows are the plain task's: a cell of the variant's setup is not one of its cells."""
    st = mc.stages["flow_tc"]
    setup = mc.setups[st.setup]
    assert setup.chunk == 16 and setup.noise == 0.0 and setup.overrides == ()
    assert mc.bases[setup.base_of(0)].recipe == "flow_transfer_cube"
    assert G.horizons(mc, st, 4) == [4, 8, 12]  # h = 12 is valid at d = 4 only because P = 16
    assert G.horizons(mc, mc.stages["flow_dyn"], 4) == [4]
    row = _row("flow_tc", "remac_best")
    run = G.finetune_run(mc, tmp_path, "flow_tc", "best_anneal", 0) / "eval_mc" / "x"
    run.mkdir(parents=True)
    cfg = {"episodes": 100, "seed": st.eval_seed, "stop_on_success": True, "init": "noise"}
    cell = {"method": "remac", "delay": 2, "horizon": 8, "episodes": 100, "successes": 90, "success_rate": 0.9}
    (run / "results.json").write_text(json.dumps({"config": {**cfg, "action_noise_std": 0.02}, "cells": [cell]}))
    assert C.find_cell(mc, tmp_path, st, row, 0, 2, 8) is None  # evaluated with the variant's noise: not this setup's
    (run / "results.json").write_text(json.dumps({"config": {**cfg, "action_noise_std": 0.0}, "cells": [cell]}))
    C._CACHE.clear()
    assert C.find_cell(mc, tmp_path, st, row, 0, 2, 8)["successes"] == 90
    rows = [r for r in R.collect(mc, tmp_path, "flow_tc") if r["method"] == "remac_best"]
    assert rows and all(r["task"] == "transfer_cube" and r["variant"] == "standard" for r in rows)


def test_targets_are_the_specs():
    """Issue 13's checks as the spec states them: d = 4 against each peer (naive + 0.20), every d
    against naive - 0.02, the drop against half of naive's."""
    def mean(method, d, s):
        return {"method": method, "d": d, "h": "mean", "success": s}
    rows = [mean("remac_best", 0, 0.9), mean("remac_best", 4, 0.85), mean("sync", 0, 0.9), mean("naive", 4, 0.6),
            mean("rtc", 4, 0.9)]
    out = R.targets(rows, mc.targets)
    assert "d=4: remac_best 0.850 >= naive 0.600 + 0.20: met" in out
    assert "d=4: remac_best 0.850 >= rtc 0.900: missed by 0.050" in out
    assert "d=0: remac_best 0.900 >= naive 0.900 - 0.02: met" in out  # naive's d = 0 is sync's
    assert any(t.startswith("drop d=0 -> 4: remac_best 0.050 <= half of naive's 0.300: met") for t in out)
    assert R.targets(rows[:1], mc.targets) == ["targets: remac_best or naive at d = 4 not measured yet"]
