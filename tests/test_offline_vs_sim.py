"""benchmarks/offline_vs_sim.py: the simulator cells it reads, how it pairs them with offline
cells, and the sign of its agreement figure, on tiny synthetic inputs."""

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import load_benchmark


@pytest.fixture(scope="module")
def ovs():
    return load_benchmark("offline_vs_sim")


def _write_eval(path: Path, ckpt: str, seed: int, cells: list[tuple], **cfg):
    path.mkdir(parents=True)
    res = {"ckpt": ckpt, "task": {"name": "toy"}, "seeds": {"first": seed * 100, "count": 10},
           "config": {"seed": seed, "delay_model": "fixed", "num_steps": 5, "init": "prefix", **cfg},
           "cells": [{"method": m, "delay": d, "horizon": h, "episodes": n, "successes": s,
                      "success_rate": s / n} for m, d, h, s, n in cells]}
    (path / "results.json").write_text(json.dumps(res))


def test_sim_cells_pool_and_skip(ovs, tmp_path):
    run = tmp_path / "runA"
    _write_eval(run / "eval_ds" / "a", "runs/runA", 1, [("naive", 2, 4, 3, 10)])
    _write_eval(run / "eval_test", "runs/runA", 2, [("naive", 2, 4, 7, 10), ("remac", 2, 4, 9, 10)])
    _write_eval(run / "eval_copy", "runs/other", 2, [("naive", 2, 4, 0, 10)])  # another run's eval: skipped
    _write_eval(run / "eval_rand", "runs/runA", 2, [("naive", 2, 4, 0, 10)], delay_model="uniform")
    (run / "score").mkdir()
    (run / "score" / "results.json").write_text(json.dumps({"held_out": [0], "cells": [{"method": "naive"}]}))
    rows = ovs.sim_cells(run)
    assert len(rows) == 3
    pooled = {(c["method"], c["d"], c["h"]): c for c in ovs.pool_cells(rows)}
    assert pooled[("naive", 2, 4)]["successes"] == 10 and pooled[("naive", 2, 4)]["episodes"] == 20
    assert pooled[("naive", 2, 4)]["success"] == pytest.approx(0.5)
    assert sorted(e["eval_seed"] for e in pooled[("naive", 2, 4)]["evals"]) == [1, 2]


def test_default_runs_finds_the_studies_nested_runs_with_unique_score_folders(ovs, tmp_path):
    root = tmp_path / "runs"
    for rel in ("flat", "abl/x", "mc/moving_ref/official_s0", "mc/moving_ref_diffusion/official_s0"):
        (root / rel / "base").mkdir(parents=True)
        _write_eval(root / rel / "eval_a", f"runs/{rel}", 2, [("naive", 0, 4, 5, 10)])
    (root / "flat" / "nested" / "base").mkdir(parents=True)  # inside a run: not another run
    _write_eval(root / "flat" / "nested" / "eval_a", "runs/flat/nested", 2, [("naive", 0, 4, 5, 10)])
    (root / "empty" / "base").mkdir(parents=True)  # no simulator cells: left out
    runs = ovs.default_runs(root)
    assert [str(r.relative_to(root)) for r in runs] == [
        "abl/x", "flat", "mc/moving_ref/official_s0", "mc/moving_ref_diffusion/official_s0"]
    names = [ovs.score_name(r, root) for r in runs]
    assert names == ["x", "flat", "mc__moving_ref__official_s0", "mc__moving_ref_diffusion__official_s0"]


def test_pairing_matches_run_method_d_h(ovs):
    sim = [{"run": "r1", "task": "t", "method": "naive", "d": 2, "h": 4, "success": 0.2},
           {"run": "r1", "task": "t", "method": "remac", "d": 2, "h": 4, "success": 0.9},
           {"run": "r2", "task": "t", "method": "remac", "d": 2, "h": 4, "success": 0.5},
           {"run": "r1", "task": "t", "method": "remac", "d": 4, "h": 4, "success": 0.1}]
    off = {("r1", "naive", 2, 4): {"l1": 1.0, "l1_exec": 1.1, "jump": 0.3},
           ("r1", "remac", 2, 4): {"l1": 0.2, "l1_exec": 0.3, "jump": 0.1},
           ("r2", "remac", 2, 4): {"l1": 0.6, "l1_exec": 0.7, "jump": 0.2},
           ("r1", "remac", 4, 8): {"l1": 9.0, "l1_exec": 9.0, "jump": 9.0}}  # other h: no match
    pairs, missing = ovs.pair_cells(sim, off)
    got = {(p["run"], p["method"], p["d"]): p["l1"] for p in pairs}
    assert got == {("r1", "naive", 2): 1.0, ("r1", "remac", 2): 0.2, ("r2", "remac", 2): 0.6}
    assert [(m["run"], m["method"], m["d"]) for m in missing] == [("r1", "remac", 4)]


def test_rank_and_spearman(ovs):
    assert list(ovs.rankdata([3, 1, 1, 2])) == [4.0, 1.5, 1.5, 3.0]
    x = np.array([0.1, 0.5, 0.3, 0.9, 0.7])
    assert ovs.spearman(x, x ** 3) == pytest.approx(1.0)
    assert ovs.spearman(x, -x) == pytest.approx(-1.0)
    assert np.isnan(ovs.spearman(x, np.ones(5)))
    try:
        from scipy.stats import spearmanr
    except ImportError:
        return
    rng = np.random.default_rng(0)
    a, b = rng.integers(0, 4, 12).astype(float), rng.normal(size=12)
    assert ovs.spearman(a, b) == pytest.approx(spearmanr(a, b).statistic)


def test_sign_agreement_positive_when_lower_error_wins(ovs):
    # two tasks; in each, lower offline l1 goes with higher success (agreement), on different scales
    pairs = []
    for task, scale in (("a", 1.0), ("b", 10.0)):
        for i, (succ, err) in enumerate([(0.9, 0.1), (0.7, 0.2), (0.5, 0.3), (0.3, 0.4), (0.1, 0.5)]):
            pairs.append({"run": task, "task": task, "method": f"m{i}", "d": i % 2, "h": 4, "success": succ,
                          "successes": int(succ * 100), "episodes": 100,
                          "l1": err * scale, "l1_exec": err * scale, "jump": -err})  # jump reversed
    st = ovs.analyse(pairs, n_perm=200, n_boot=200)
    assert st["pooled"]["l1"]["rho"] == pytest.approx(-1.0) and st["pooled"]["l1"]["agree"] == pytest.approx(1.0)
    assert st["pooled"]["jump"]["agree"] == pytest.approx(-1.0)
    assert st["per_task"]["b"]["l1"]["n"] == 5
    assert st["pooled"]["l1"]["p_perm"] < 0.05
    assert st["pooled"]["l1"]["ci95"] is not None
    # same-(task, d, h) pairs: d = 0 holds m0, m2, m4 and d = 1 m1, m3 in each task: 3 + 1 pairs a task
    assert st["method_pairs"]["l1"]["pairs"] == 8 and st["method_pairs"]["l1"]["agree"] == 1.0
    assert st["method_pairs"]["jump"]["agree"] == 0.0
    assert st["clear_method_pairs"]["jump"]["disagree"]


def test_concordance_ignores_other_groups_and_ties(ovs):
    succ = [0.9, 0.1, 0.5, 0.5]
    err = [0.2, 0.1, 1.0, 0.0]  # group g1 disagrees; g2 is a success tie: not counted
    c = ovs.pair_concordance(succ, err, ["g1", "g1", "g2", "g2"])
    assert c == {"pairs": 1, "agree": 0.0}


def test_copies_of_one_policy_pool(ovs):
    row = {"task": "t", "method": "remac", "d": 2, "h": 4, "successes": 3, "episodes": 10, "eval_seed": 2,
           "source": "eval", "sampler": {"num_steps": 5}}
    rows = [{**row, "run": "r1"}, {**row, "run": "r1_copy", "successes": 5}, {**row, "run": "r2"}]
    same = {"r1": "A", "r1_copy": "A", "r2": "B"}
    cells = ovs.pool_cells(rows, lambda run, method: same[run])
    assert sorted((c["runs"], c["successes"], c["episodes"]) for c in cells) == [
        (["r1", "r1_copy"], 8, 20), (["r2"], 3, 10)]
    assert len(ovs.pool_cells(rows)) == 3  # by run: no pooling


def test_score_cells_falls_back_to_one_method_at_a_time(ovs, monkeypatch, tmp_path):
    calls = []

    def fake(run, cells, out, samples, dry=False):
        methods = sorted({c["method"] for c in cells})
        calls.append((out.name, methods))
        if "a2c2" in methods:
            return {"out": str(out), "error": "MissingPolicy: no head"}
        return {"out": str(out), "reused": False, "result": {"cells": []}}

    monkeypatch.setattr(ovs, "ensure_score", fake)
    cells = [{"method": m, "d": 2, "h": 4} for m in ("naive", "a2c2", "remac")]
    got = ovs.score_cells(tmp_path, cells, tmp_path / "h4", 1)
    assert calls[0] == ("h4", ["a2c2", "naive", "remac"])
    assert [Path(g["out"]).name for g in got] == ["h4_a2c2", "h4_naive", "h4_remac"]
    assert ["error" in g for g in got] == [True, False, False]


def test_no_score_reads_the_one_method_folders_too(ovs, tmp_path):
    """--no-score (dry) must reuse the per-method folders a failed combined score left, as a
    scoring run does: before, dry mode stopped at the missing combined folder."""
    sampler = {"num_steps": 5, "init": "prefix"}
    cells = [{"method": m, "d": 2, "h": 4, "sampler": sampler} for m in ("a2c2", "naive")]
    res = {"config": {"samples": 1, **sampler},
           "cells": [{"method": "naive", "delay": 2, "horizon": 4, "l1": 0.5}]}
    (tmp_path / "h4_naive").mkdir()
    (tmp_path / "h4_naive" / "results.json").write_text(json.dumps(res))
    got = ovs.score_cells(tmp_path, cells, tmp_path / "h4", 1, dry=True)
    assert [Path(g["out"]).name for g in got] == ["h4_a2c2", "h4_naive"]
    assert "error" in got[0] and got[1]["reused"] and got[1]["result"] == res


def test_covers_checks_cells_and_settings(ovs):
    res = {"config": {"samples": 1, "num_steps": 5, "init": "prefix"},
           "cells": [{"method": "naive", "delay": 2, "horizon": 4, "l1": 0.5}]}
    assert ovs._covers(res, {("naive", 2, 4)}, 1, {"num_steps": 5, "init": "prefix"})
    assert not ovs._covers(res, {("naive", 4, 4)}, 1, {"num_steps": 5})
    assert not ovs._covers(res, {("naive", 2, 4)}, 4, {"num_steps": 5})
    assert not ovs._covers(res, {("naive", 2, 4)}, 1, {"num_steps": 10})


def test_two_heads_on_one_base_are_two_policies(ovs, tmp_path):
    runs = []
    for i, head in enumerate((b"head-one", b"head-two")):
        run = tmp_path / f"run{i}"
        (run / "base").mkdir(parents=True)
        (run / "base" / "model.safetensors").write_bytes(b"the same base")
        (run / "a2c2" / "base").mkdir(parents=True)
        (run / "a2c2" / "base" / "model.safetensors").write_bytes(head)
        runs.append(run)
    assert ovs.policy_fingerprint(runs[0], "naive") == ovs.policy_fingerprint(runs[1], "naive")
    assert ovs.policy_fingerprint(runs[0], "a2c2") != ovs.policy_fingerprint(runs[1], "a2c2")


def test_one_runs_cells_under_two_samplers_pair_with_their_own_scores(ovs):
    prefix, noise = {"init": "prefix", "num_steps": 5}, {"init": "noise", "num_steps": 5}
    sim = [{"run": "r", "task": "t", "method": "remac", "d": 0, "h": 2, "success": 0.0, "sampler": prefix},
           {"run": "r", "task": "t", "method": "remac", "d": 0, "h": 2, "success": 0.8, "sampler": noise}]
    off = {("r", "remac", 0, 2, ovs.sampler_key(prefix)): {"l1": 0.13, "l1_exec": 0.14, "jump": 0.15},
           ("r", "remac", 0, 2, ovs.sampler_key(noise)): {"l1": 0.05, "l1_exec": 0.06, "jump": 0.07}}
    pairs, missing = ovs.pair_cells(sim, off)
    assert not missing and [(p["success"], p["l1"]) for p in pairs] == [(0.0, 0.13), (0.8, 0.05)]
