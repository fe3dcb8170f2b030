"""``remac.preset=auto``'s choice over a study's validation stages (``reports.select``).

A user's `fit ... remac.preset=auto` trains its candidates beside one run and applies the rule of
``remac_ft.auto.candidates.choose`` to their validation episodes. A study that has already
evaluated the same candidates at scale (e.g. ``peers``: ``flow_select`` and ``flow_peers_select``
on the seed-0 base, validation seeds) gets the same rule over those rows, so auto's choice at
the recipe's scale is one `study report` away and is computed by the code auto runs: per d the
mean over the reference's cells at that d (auto's per-d mean over h), then the mean over d,
never more than ``tolerance`` below the reference at any d. A method not evaluated at every cell
of the reference is listed, not chosen.
"""

from __future__ import annotations

from pathlib import Path

from remac_ft.auto.candidates import choose
from remac_ft.execution.report import write_json


def select(rows: list[dict], reference: str = "naive", tolerance: float = 0.02,
           exclude: tuple[str, ...] = ("sync",), stands_for_reference: tuple[str, ...] = ("sync",)) -> dict:
    """Auto's rule over per-cell rows (``h`` an int; ``h = "mean"`` rows are ignored): one
    candidate per method, its success keyed by the reference's (d, h) cells. A cell the
    reference lacks is filled from a ``stands_for_reference`` row (sync: naive at d = 0 is sync,
    which a study measures once as its own row)."""
    cells: dict[str, dict[tuple[int, int], float]] = {}
    stand_in: dict[tuple[int, int], float] = {}
    for r in rows:
        if r["h"] == "mean":
            continue
        c = (int(r["d"]), int(r["h"]))
        if r["method"] in stands_for_reference:
            stand_in.setdefault(c, float(r["success"]))
        if r["method"] not in exclude:
            cells.setdefault(r["method"], {})[c] = float(r["success"])
    if reference not in cells:
        raise ValueError(f"reports.select: no {reference} rows in the stages it names; "
                         f"add a {reference} row to one of them (every candidate is held to it)")
    ref = cells[reference] = {**stand_in, **cells[reference]}
    table = {reference: ref}
    incomplete = {}
    for m, sr in cells.items():
        if m == reference:
            continue
        missing = sorted(set(ref) - set(sr))
        if missing:
            incomplete[m] = [list(c) for c in missing]
        else:
            table[m] = {c: sr[c] for c in ref}
    winner, table_rows = choose({m: _per_delay(sr) for m, sr in table.items()}, tolerance)
    for r in table_rows:  # and the cells, as "d,h" (JSON keys)
        r["success_by_cell"] = {f"{d},{h}": v for (d, h), v in sorted(table[r["candidate"]].items())}
    return {"rule": f"per d the mean over the {reference} cells at that d; the mean over d; never more than "
                    f"{tolerance:.2f} below {reference} at any d (remac_ft.auto.candidates.choose, as "
                    f"remac.preset=auto)",
            "cells": [list(c) for c in sorted(ref)], "choice": winner, "candidates": table_rows,
            "not_measured_at_every_cell": incomplete}


def _per_delay(by_cell: dict[tuple[int, int], float]) -> dict[int, float]:
    """Success per d: the mean over that d's cells (auto's per-d mean over h)."""
    per: dict[int, list[float]] = {}
    for (d, _), v in sorted(by_cell.items()):
        per.setdefault(d, []).append(v)
    return {d: sum(v) / len(v) for d, v in per.items()}


def markdown(res: dict) -> str:
    lines = [f"auto's choice: **{res['choice']}** ({res['rule']})", "",
             "| candidate | mean | worst vs reference | eligible |", "|---|---|---|---|"]
    for r in sorted(res["candidates"], key=lambda r: -r["mean_success"]):
        mark = " (chosen)" if r["chosen"] else ""
        lines.append(f"| {r['candidate']}{mark} | {r['mean_success']:.3f} | {r['worst_vs_naive']:+.3f} | "
                     f"{'yes' if r['eligible'] else 'no'} |")
    for m, miss in res["not_measured_at_every_cell"].items():
        lines.append(f"| {m} | not measured at {len(miss)} cell(s), e.g. d,h = {miss[0][0]},{miss[0][1]} | | |")
    return "\n".join(lines)


def report(spec, root: Path, collect) -> dict | None:
    """The choice over ``spec.select.stages``' rows (``collect(spec, root, stage)``), written to
    ``<results_dir>/<spec>_select.json``; None when nothing is measured yet."""
    s = spec.select
    rows = [r for st in s.stages for r in collect(spec, root, st)]
    if not any(r["method"] == s.reference for r in rows):
        return None
    res = select(rows, s.reference, s.tolerance, s.exclude, s.stands_for_reference)
    used = {c["candidate"] for c in res["candidates"]} | set(s.stands_for_reference)
    cells = {tuple(c) for c in res["cells"]}
    cmd = f"remac-ft study report {spec.name} stage={','.join(s.stages)}"
    write_json(Path(root) / spec.results_dir / f"{spec.name}_select.json",
               {"command": cmd, "stages": list(s.stages), **res,
                "rows": [r for r in rows if r["method"] in used and r["h"] != "mean" and (r["d"], r["h"]) in cells]})
    return res
