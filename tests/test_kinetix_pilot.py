"""benchmarks/kinetix_pilot.py's `policy`: a second finetune of the same base is recorded under
its own row name, so it does not collide with the first run's `remac` rows."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _load():
    spec = importlib.util.spec_from_file_location("kinetix_pilot_t", ROOT / "benchmarks" / "kinetix_pilot.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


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
