"""`reports.select`: remac.preset=auto's rule over a study's validation rows."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from remac_ft.seeds import VALIDATION_EVAL_SEED
from remac_ft.studies import select as SEL
from remac_ft.studies import spec as S

ROOT = Path(__file__).resolve().parents[1]


def _rows(method, by_cell):
    return [{"method": method, "d": d, "h": h, "success": v} for (d, h), v in by_cell.items()]


CELLS = [(0, 4), (2, 4), (4, 4)]


def test_the_rule_picks_the_best_mean_among_those_never_below_naive():
    rows = (_rows("naive", dict(zip(CELLS, (0.90, 0.60, 0.40))))
            + _rows("fast_but_loses_d0", dict(zip(CELLS, (0.80, 0.90, 0.90))))  # best mean, 0.10 below at d = 0
            + _rows("steady", dict(zip(CELLS, (0.89, 0.70, 0.60))))  # 0.01 below at d = 0: inside the tolerance
            + _rows("partial", {(0, 4): 1.0, (4, 4): 1.0})  # not at every cell: listed, never chosen
            + _rows("sync", {(0, 4): 0.95})
            + [{"method": "steady", "d": 0, "h": "mean", "success": 0.0}])  # pooled rows are ignored
    res = SEL.select(rows)
    assert res["choice"] == "steady"
    by = {r["candidate"]: r for r in res["candidates"]}
    assert not by["fast_but_loses_d0"]["eligible"] and by["fast_but_loses_d0"]["worst_vs_naive"] == pytest.approx(-0.10)
    assert by["steady"]["mean_success"] == pytest.approx((0.89 + 0.70 + 0.60) / 3)
    assert res["not_measured_at_every_cell"] == {"partial": [[2, 4]]}
    assert "sync" not in by
    assert SEL.select(rows, tolerance=0.2)["choice"] == "fast_but_loses_d0"
    # as auto: per d the mean over that d's cells, so one cell below naive is averaged with its d's others
    two_h = (_rows("naive", {(0, 2): 0.9, (0, 4): 0.9, (2, 4): 0.5})
             + _rows("x", {(0, 2): 0.85, (0, 4): 0.95, (2, 4): 0.6}))
    res2 = SEL.select(two_h)
    assert res2["choice"] == "x"
    assert {r["candidate"]: r["success_by_delay"] for r in res2["candidates"]}["x"] == {"0": pytest.approx(0.9), "2": 0.6}
    assert "**steady**" in SEL.markdown(res)


def test_sync_stands_for_naive_at_d0_where_a_study_measured_it_once():
    rows = (_rows("naive", {(2, 4): 0.5}) + _rows("sync", {(0, 4): 0.95})
            + _rows("loses_d0", {(0, 4): 0.80, (2, 4): 0.9}) + _rows("keeps_d0", {(0, 4): 0.94, (2, 4): 0.6}))
    res = SEL.select(rows)
    assert res["cells"] == [[0, 4], [2, 4]]
    assert res["choice"] == "keeps_d0"  # without sync's d = 0, loses_d0 (0.15 below sync there) would win
    assert SEL.select(rows, stands_for_reference=())["choice"] == "loses_d0"


def test_without_the_reference_the_rule_says_what_to_add():
    with pytest.raises(ValueError, match="no naive rows"):
        SEL.select(_rows("a", {(0, 4): 1.0}))


def test_peers_spec_chooses_over_its_validation_stages_and_a_bad_stage_is_named(tmp_path):
    spec = S.load("peers", ROOT)
    assert spec.select is not None and spec.select.stages == ("flow_select", "flow_peers_select")
    for st in spec.select.stages:
        assert spec.stages[st].eval_seed == VALIDATION_EVAL_SEED  # auto chooses on validation episodes only
    (tmp_path / "studies").mkdir()
    for f in (ROOT / "studies").glob("*.yaml"):
        shutil.copy(f, tmp_path / "studies" / f.name)
    p = tmp_path / "studies" / "peers.yaml"
    p.write_text(p.read_text().replace("select: {stages: [flow_select, flow_peers_select]",
                                       "select: {stages: [flow_selekt, flow_peers_select]"))
    with pytest.raises(S.SpecError, match="unknown stage 'flow_selekt'; did you mean 'flow_select'"):
        S.load("peers", tmp_path)


def test_report_writes_the_choice_with_the_rows_it_used(tmp_path):
    spec = S.load("peers", ROOT)
    per_stage = {"flow_select": _rows("naive", dict(zip(CELLS, (0.9, 0.5, 0.3)))) + _rows("ttrtc", dict(zip(CELLS, (0.9, 0.8, 0.7)))),
                 "flow_peers_select": _rows("a2c2", dict(zip(CELLS, (0.95, 0.85, 0.75))))}
    res = SEL.report(spec, tmp_path, lambda spec, root, st: per_stage[st])
    assert res["choice"] == "a2c2"
    out = json.loads((tmp_path / spec.results_dir / "peers_select.json").read_text())
    assert out["choice"] == "a2c2" and out["command"].startswith("remac-ft study report peers")
    assert {r["method"] for r in out["rows"]} == {"naive", "ttrtc", "a2c2"} and len(out["rows"]) == 9
