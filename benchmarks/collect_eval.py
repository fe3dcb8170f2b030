"""Merge several `remac-ft eval` outputs of one run into per-h and pooled success tables.

    python benchmarks/collect_eval.py runs/flow_transfer_cube/eval_* --out benchmarks/results/flow_tc_async.json

An evaluation that covers many methods and horizons is often run in pieces (BID alone costs
16 samples per query); this reads every ``results.json`` given, keeps one cell per
(method, d, h) (a later file never silently replaces an earlier one: a duplicate is an
error), and prints a markdown table per h plus the table pooled over the h (successes
summed, one Wilson interval: the harness's own ``mean_over_horizons``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from remac_ft.execution.metrics import mean_over_horizons  # noqa: E402


def load_cells(paths: list[str]) -> dict[tuple[str, int, int], dict]:
    cells: dict[tuple[str, int, int], dict] = {}
    for p in paths:
        f = Path(p) / "results.json" if Path(p).is_dir() else Path(p)
        res = json.loads(f.read_text())
        for c in res["cells"]:
            key = (c["method"], int(c["delay"]), int(c["horizon"]))
            if key in cells:
                raise SystemExit(f"{f}: cell {key} is also in {cells[key]['source']}; pass each cell once")
            cells[key] = {**c, "source": str(f)}
    return cells


def table(rows: dict[str, dict[int, dict]], delays: list[int]) -> list[str]:
    out = ["| method | " + " | ".join(f"d={d}" for d in delays) + " |", "|---|" + "---|" * len(delays)]
    for m, by_d in rows.items():
        cells = []
        for d in delays:
            c = by_d.get(d)
            cells.append("-" if c is None else f"{c['success_rate']:.2f} [{c['success_ci'][0]:.2f}, {c['success_ci'][1]:.2f}]")
        out.append(f"| {m} | " + " | ".join(cells) + " |")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("evals", nargs="+", help="eval output directories (or results.json files)")
    ap.add_argument("--out", help="write the merged cells and pooled rows to this JSON file")
    a = ap.parse_args(argv)
    cells = load_cells(a.evals)
    methods = list(dict.fromkeys(k[0] for k in cells))
    delays = sorted({k[1] for k in cells})
    horizons = sorted({k[2] for k in cells})
    lines = []
    for h in horizons:
        rows = {m: {d: cells[(m, d, h)] for d in delays if (m, d, h) in cells} for m in methods}
        lines += [f"success rate [95% Wilson], h = {h}", "", *table(rows, delays), ""]
    pooled: dict[str, dict[int, dict]] = {}
    for m in methods:
        for d in delays:
            cs = [cells[(m, d, h)] for h in horizons if (m, d, h) in cells]
            if not cs:
                continue
            pooled.setdefault(m, {})[d] = {**mean_over_horizons(cs), "horizons": [c["horizon"] for c in cs]}
    # a method that lacks some h is labelled with the h it was pooled over, never silently
    labelled = {}
    for m, by_d in pooled.items():
        hs = sorted({h for v in by_d.values() for h in v["horizons"]})
        labelled[m if hs == horizons else f"{m} (h in {hs} only)"] = by_d
    lines += [f"success rate pooled over h in {horizons}", "", *table(labelled, delays)]
    print("\n".join(lines))
    if a.out:
        from remac_ft.execution.report import write_json

        write_json(Path(a.out), {"sources": a.evals, "cells": list(cells.values()), "pooled": {
            m: {str(d): v for d, v in by_d.items()} for m, by_d in pooled.items()}})
    return 0


if __name__ == "__main__":
    sys.exit(main())
