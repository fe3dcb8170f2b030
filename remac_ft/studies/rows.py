"""The row schema of ``benchmarks/results/method_comparison.json``: one table of every method,
merged by key (moved here from benchmarks/comparison.py: the study engine writes it).

Several studies (and several engineers) add rows to the same file, so rows are *merged*:
a row is identified by (task, variant, policy, method, d, h) and a new row replaces only
the row with its key; every other row is kept. The top-level ``"command"`` lists, once
each, the commands that regenerate the file's rows (joined by `` && ``); each row also
names its own ``command``.

Row schema: ``task``, ``variant`` (the task variant; ``standard`` for the plain ALOHA
task), ``policy``, ``method``, ``d``, ``h`` (int or "mean"), ``success``, ``ci_low``,
``ci_high`` (95% Wilson), ``episodes``, ``seeds`` (the training seeds pooled in the row),
``eval_seed`` (``remac_ft.seeds.eval_seeds(eval_seed, ...)``), ``per_seed`` (success per
training seed) and ``command``. Pooling training seeds puts their episodes in one
binomial; ``per_seed`` shows the spread between seeds that this interval leaves out.
"""

from __future__ import annotations

import json
from pathlib import Path

from remac_ft.execution.metrics import wilson_interval
from remac_ft.execution.report import write_json

PATH = Path("benchmarks") / "results" / "method_comparison.json"  # relative to the repository root
KEY = ("task", "variant", "policy", "method", "d", "h")


def pooled_row(cells: list[tuple[int, dict]], **key) -> dict:
    """One row from the cells (training seed, eval cell) of one (method, d, h)."""
    n = sum(int(c["episodes"]) for _, c in cells)
    k = sum(int(c["successes"]) for _, c in cells)
    lo, hi = wilson_interval(k, n)
    return {**key, "success": k / n if n else None, "ci_low": lo, "ci_high": hi, "episodes": n,
            "seeds": sorted(s for s, _ in cells),
            "per_seed": {str(s): c["success_rate"] for s, c in sorted(cells, key=lambda x: x[0])}}


def merge_rows(new_rows: list[dict], command: str, path: Path = PATH, owned: dict | None = None) -> dict:
    """Replace the rows of ``path`` that share a key with ``new_rows``; keep all others. With
    ``owned`` (key -> value), the rows matching all of it belong to the caller and are all
    replaced (so a row the caller no longer produces does not linger)."""
    path = Path(path)
    data = json.loads(path.read_text()) if path.exists() else {"command": "", "rows": []}
    for r in new_rows:
        missing = [k for k in (*KEY, "success", "ci_low", "ci_high", "episodes", "seeds") if k not in r]
        if missing:
            raise ValueError(f"method_comparison row {r} lacks the keys {missing}")
    fresh = {tuple(r[k] for k in KEY) for r in new_rows}
    keep = [r for r in data.get("rows", []) if not (owned and all(r.get(k) == v for k, v in owned.items()))]
    rows = [r for r in keep if tuple(r.get(k) for k in KEY) not in fresh] + list(new_rows)
    rows.sort(key=lambda r: tuple(str(r[k]).zfill(4) if k in ("d", "h") else str(r[k]) for k in KEY))
    commands = [c for c in str(data.get("command", "")).split(" && ") if c]
    if command not in commands:
        commands.append(command)
    out = {**data, "command": " && ".join(commands), "rows": rows}
    write_json(path, out)
    return out
