"""benchmarks/kinetix_pilot.py's `policy`: a second finetune of the same base is recorded under
its own row name, so it does not collide with the first run's `remac` rows; a sweep evaluated
in several folders pools into one entry that replaces the partial one, and folders of two
protocols (or a cell twice) are refused; an earlier pilot of a level keeps its own variant; the
mean over levels covers only what every level has."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import load_benchmark


def _load():
    return load_benchmark("kinetix_pilot")


kp = _load()


def _results(run: Path) -> None:
    cells = [{"method": m, "delay": d, "horizon": h, "episodes": 256, "successes": k, "success_rate": k / 256}
             for m, k in (("naive", 200), ("remac", 250)) for d, h in ((0, 1), (4, 4))]
    (run / "eval_fit").mkdir(parents=True)
    (run / "eval_fit" / "results.json").write_text(json.dumps(
        {"task": {"name": "kinetix_h17_unicycle"}, "config": {"seed": 0}, "cells": cells}))


def test_policy_renames_and_keeps_only_the_named_methods(tmp_path):
    run = tmp_path / "best"
    _results(run)
    every = kp.policy(run, "eval_fit", None)
    assert set(every) == {"naive", "remac"} and every["remac"]["method"] == "remac"
    best = kp.policy(run, "eval_fit", None, {"remac": "remac_best"})
    assert set(best) == {"remac"}  # naive of the second run is the first run's naive: left out
    rows = kp._policy_rows(best["remac"])
    assert {r["method"] for r in rows} == {"remac_best"} and {r["task"] for r in rows} == {"h17_unicycle"}
    assert [r["success"] for r in rows if r["d"] == 4 and r["h"] == "mean"] == [250 / 256]


def _folder(run: Path, name: str, cells, seed: int = 0) -> None:
    (run / name).mkdir(parents=True)
    (run / name / "results.json").write_text(json.dumps(
        {"task": {"name": "kinetix_h17_unicycle"}, "config": {"seed": seed, "episodes": 256},
         "cells": [{"method": m, "delay": d, "horizon": h, "episodes": 256, "successes": k, "success_rate": k / 256}
                   for m, d, h, k in cells]}))


def test_policy_pools_a_sweep_run_in_parts_and_supersedes_the_part(tmp_path, monkeypatch):
    run = tmp_path / "run"
    _folder(run, "eval_h4", [("naive", 0, 4, 128), ("naive", 4, 4, 64)])
    _folder(run, "eval_d0", [("naive", 0, 1, 256), ("naive", 0, 2, 192)])
    e = kp.policy(run, "eval_h4,eval_d0", None)["naive"]
    assert [(c["delay"], c["horizon"]) for c in e["cells"]] == [(0, 1), (0, 2), (0, 4), (4, 4)]
    d0 = [r for r in kp._policy_rows(e) if r["d"] == 0 and r["h"] == "mean"][0]
    assert d0["horizons"] == [1, 2, 4] and abs(d0["success"] - (256 + 192 + 128) / 3 / 256) < 1e-12

    # the pooled entry replaces the h = 4 entry of the same run and method, here and in the file
    monkeypatch.setattr(kp, "FIG", tmp_path / "figures.json")
    out = tmp_path / "kinetix.json"
    kp.main(["policy", "--run", str(run), "--eval-dir", "eval_h4"])
    kp.main(["write", "--out", str(out)])
    assert {r["h"] for r in json.loads(out.read_text())["rows"]} == {4, "mean"}
    kp.FIG.unlink()  # a new machine: only the committed file remembers the h = 4 entry
    kp.main(["policy", "--run", str(run), "--eval-dir", "eval_h4,eval_d0"])
    kp.main(["write", "--out", str(out)])
    rows = json.loads(out.read_text())["rows"]
    assert [r["h"] for r in rows if r["d"] == 0] == [1, 2, 4, "mean"]  # once each, not twice


def test_policy_refuses_to_pool_two_protocols_or_a_repeated_cell(tmp_path):
    run = tmp_path / "run"
    _folder(run, "a", [("naive", 0, 4, 128)])
    _folder(run, "b", [("naive", 0, 1, 200)], seed=1)
    _folder(run, "c", [("naive", 0, 4, 100)])
    with pytest.raises(SystemExit, match="one protocol"):
        kp.policy(run, "a,b", None)
    with pytest.raises(SystemExit, match="d=0, h=4 is in both a and c with different results"):
        kp.policy(run, "a,c", None)
    _folder(run, "e", [("naive", 0, 4, 128), ("naive", 0, 2, 64)])  # a sweep that reran a's seeded cell
    cells = kp.policy(run, "a,e", None)["naive"]["cells"]
    assert [(c["delay"], c["horizon"], c["successes"]) for c in cells] == [(0, 2, 64), (0, 4, 128)]  # once
    only4 = kp.policy(run, "a,e", None, horizons={4})["naive"]["cells"]
    assert [(c["delay"], c["horizon"]) for c in only4] == [(0, 4)]  # the sweep's other h left to its own file


def test_variant_keeps_an_earlier_pilot_of_the_level_apart(tmp_path, monkeypatch):
    """A level's earlier pilot (e.g. its one-expert-seed base) stays in the file under its own
    variant beside the current one, so (task, variant, method, d, h) never repeats."""
    old, new = tmp_path / "old", tmp_path / "new"
    _folder(old, "eval_h4", [("naive", 0, 4, 100)])
    _folder(new, "eval_h4", [("naive", 0, 4, 200)])
    monkeypatch.setattr(kp, "FIG", tmp_path / "figures.json")
    out = tmp_path / "kinetix.json"
    kp.main(["policy", "--run", str(old), "--eval-dir", "eval_h4", "--variant", "pilot_one_expert_seed"])
    kp.main(["policy", "--run", str(new), "--eval-dir", "eval_h4"])
    kp.main(["write", "--out", str(out)])
    rows = [r for r in json.loads(out.read_text())["rows"] if r["h"] == 4]
    assert sorted((r["variant"], r["success"]) for r in rows) == [("pilot", 200 / 256),
                                                                  ("pilot_one_expert_seed", 100 / 256)]


def test_level_mean_only_over_what_every_level_has():
    def row(task, method, d, h, success, horizons=None):
        r = {"task": task, "variant": "pilot", "policy": "flow", "method": method, "d": d, "h": h, "success": success}
        return r | ({"horizons": horizons} if horizons else {})

    rows = [row("a", "naive", 0, 4, 0.8), row("b", "naive", 0, 4, 0.4), row("a", "rtc", 0, 4, 0.9),
            row("a", "naive", 0, "mean", 0.7, [1, 2, 4]), row("b", "naive", 0, "mean", 0.4, [4]),
            row("a", "naive", 4, "mean", 0.5, [4]), row("b", "naive", 4, "mean", 0.1, [4])]
    assert kp.level_mean(rows, ["a", "b"], 4) == {"naive": {0: pytest.approx(0.6)}}  # rtc: level b lacks it
    # RTC's mean over h on one level and h = 4 alone on the other are not averaged
    assert kp.level_mean(rows, ["a", "b"], "mean") == {"naive": {4: pytest.approx(0.3)}}
    with pytest.raises(SystemExit, match="no pilot rows at h=4 for c"):
        kp.level_mean(rows, ["a", "c"], 4)
