"""remac_ft/studies/rows.py: method_comparison.json rows merge by key, never overwrite the file."""

from __future__ import annotations

import json

import pytest

from remac_ft.studies import rows as comparison


def cell(k, n=100):
    return {"episodes": n, "successes": k, "success_rate": k / n}


def row(method, d, k, seeds=(0,)):
    return {**comparison.pooled_row([(s, cell(k)) for s in seeds], task="transfer_cube", variant="standard",
                                    policy="act", method=method, d=d, h=4), "command": "cmd A"}


def test_pooled_row_sums_episodes_of_the_training_seeds():
    r = comparison.pooled_row([(1, cell(30)), (0, cell(50))], task="t", variant="v", policy="act",
                              method="remac", d=2, h=4)
    assert (r["success"], r["episodes"], r["seeds"]) == (0.4, 200, [0, 1])
    assert r["per_seed"] == {"0": 0.5, "1": 0.3}
    assert r["ci_low"] < 0.4 < r["ci_high"]


def test_merge_replaces_rows_by_key_and_keeps_the_others(tmp_path):
    path = tmp_path / "method_comparison.json"
    comparison.merge_rows([row("ttrtc", 2, 10), row("naive", 2, 20)], "cmd B", path)  # another study's rows
    comparison.merge_rows([row("naive", 2, 70), row("remac_prefix", 2, 90, seeds=(0, 1))], "cmd A", path)
    data = json.loads(path.read_text())
    got = {(r["method"], r["d"]): r["success"] for r in data["rows"]}
    assert got == {("ttrtc", 2): 0.1, ("naive", 2): 0.7, ("remac_prefix", 2): 0.9}
    assert data["command"] == "cmd B && cmd A"
    comparison.merge_rows([row("naive", 2, 60)], "cmd A", path)  # rerun: the command is listed once
    data = json.loads(path.read_text())
    assert data["command"] == "cmd B && cmd A" and len(data["rows"]) == 3
    bad = row("naive", 3, 1)
    del bad["ci_low"]
    with pytest.raises(ValueError, match="lacks the keys"):
        comparison.merge_rows([bad], "cmd A", path)
    assert json.loads(path.read_text()) == data  # nothing half-written
