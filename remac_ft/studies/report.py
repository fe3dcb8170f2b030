"""A stage's results: rows pooled over its training seeds (``rows.pooled_row``: one per
(method, d, h) and one per (method, d) with ``h = "mean"``), written to its results file
(merged into ``method_comparison.json`` by key, or its own file), the markdown tables and the
target checks the spec states. Rows come from the cells on disk, else from the committed rows
(``cells.find_cell``), so ``study report`` on a fresh checkout rewrites the committed file as it is.
"""

from __future__ import annotations

from pathlib import Path

from remac_ft.execution.report import write_json
from remac_ft.studies.cells import find_cell, results_path
from remac_ft.studies.graph import horizons
from remac_ft.studies.rows import merge_rows, pooled_row
from remac_ft.studies.spec import Spec, Targets


def command(spec: Spec, stage_name: str) -> str:
    st = spec.stages[stage_name]
    return st.command or f"remac-ft study run {spec.name} stage={stage_name}"


def collect(spec: Spec, root: Path, stage_name: str) -> list[dict]:
    """Rows pooled over the stage's training seeds: every (method, d, h) and (method, d, "mean")."""
    st = spec.stages[stage_name]
    setup = spec.setups[st.setup]
    rows = []
    for row in st.rows:
        for d in row.delays:
            valid = horizons(spec, st, d)
            per_h = {}
            for h in valid:
                cells = [(s, c) for s in st.seeds if (c := find_cell(spec, root, st, row, s, d, h)) is not None]
                if cells:
                    per_h[h] = cells
            key = {"task": setup.task, "variant": setup.variant, "policy": setup.policy, "method": row.method, "d": d}
            extra = {"eval_seed": st.eval_seed, "harness": row.harness, "finetune": row.finetune or "base",
                     "eval_overrides": list(row.sampling), "stage": stage_name}
            for h, cells in per_h.items():
                rows.append({**pooled_row(cells, **key, h=h), **extra})
            full = [s for s in st.seeds if valid and all(any(x == s for x, _ in per_h.get(h, [])) for h in valid)]
            if full:  # the mean pools every valid h of the seeds that have them all, one Wilson interval
                merged: dict[int, dict] = {}
                for h in valid:
                    for s, c in per_h[h]:
                        if s in full:
                            m = merged.setdefault(s, {"episodes": 0, "successes": 0})
                            m["episodes"] += int(c["episodes"])
                            m["successes"] += int(c["successes"])
                for m in merged.values():
                    m["success_rate"] = m["successes"] / m["episodes"]
                rows.append({**pooled_row(list(merged.items()), **key, h="mean"), **extra, "horizons": valid})
    return rows


def markdown(rows: list[dict], episodes: int = 100) -> str:
    """The mean over valid h per d (with its interval and how many training seeds it pools),
    then the h = d cells, where naive fails (each pooled over the seeds that have it)."""
    means = [r for r in rows if r["h"] == "mean"]
    methods = list(dict.fromkeys(r["method"] for r in rows))
    lines = ["| method | d=0 | d=1 | d=2 | d=3 | d=4 |", "|---|---|---|---|---|---|"]
    for m in methods:
        by_d = {r["d"]: r for r in means if r["method"] == m}
        cells = [f"{by_d[d]['success']:.2f} [{by_d[d]['ci_low']:.2f}, {by_d[d]['ci_high']:.2f}] ({len(by_d[d]['seeds'])})"
                 if d in by_d else "" for d in range(5)]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    lines.append("(mean over every valid h [95% Wilson], pooled over the training seeds that have every h (how many))")
    lines += ["", "| method | h=d=1 | h=d=2 | h=d=3 | h=d=4 | d=0, h=1 | d=0, h=2 |", "|---|---|---|---|---|---|---|"]
    per = {(r["method"], r["d"], r["h"]): r for r in rows if r["h"] != "mean"}
    for m in methods:
        cells = [per.get((m, d, d)) for d in (1, 2, 3, 4)] + [per.get((m, 0, h)) for h in (1, 2)]
        if any(cells):
            lines.append(f"| {m} | " + " | ".join(f"{c['success']:.2f} ({len(c['seeds'])})" if c else "" for c in cells) + " |")
    lines.append(f"(per cell, pooled over the training seeds measured (how many); {episodes} episodes a seed)")
    return "\n".join(lines)


def targets(rows: list[dict], t: Targets) -> list[str]:
    """The spec's target checks for ``t.method`` (means over valid h)."""
    mean = {(r["method"], r["d"]): r["success"] for r in rows if r["h"] == "mean"}
    if t.sync_as and ("sync", 0) in mean:
        mean[(t.sync_as, 0)] = mean[("sync", 0)]
    best, D, out = t.method, t.at_d, []
    first_peer = t.peers[0][0] if t.peers else t.every_d_peer
    if (best, D) not in mean or (first_peer and (first_peer, D) not in mean):
        return [f"targets: {best} or {first_peer} at d = {D} not measured yet"]
    bD = mean[(best, D)]
    for peer, margin in t.peers:
        if (peer, D) in mean:
            need = mean[(peer, D)] + margin
            sign = f" {'+' if margin > 0 else '-'} {abs(margin):.2f}" if margin else ""
            out.append(f"d={D}: {best} {bD:.3f} >= {peer} {mean[(peer, D)]:.3f}{sign}: "
                       f"{'met' if bD >= need - 1e-9 else f'missed by {need - bD:.3f}'}")
    p = t.every_d_peer
    for d in range(D + 1) if p else ():
        if (best, d) in mean and (p, d) in mean:
            gap = mean[(best, d)] - (mean[(p, d)] - t.every_d_slack)
            out.append(f"d={d}: {best} {mean[(best, d)]:.3f} >= {p} {mean[(p, d)]:.3f} - {t.every_d_slack:.2f}: "
                       f"{'met' if gap >= -1e-9 else f'missed by {-gap:.3f}'}")
    p = t.drop_peer
    if p and (best, 0) in mean and (p, 0) in mean and (p, D) in mean:
        drop, pdrop = mean[(best, 0)] - bD, mean[(p, 0)] - mean[(p, D)]
        frac = "half" if t.drop_fraction == 0.5 else f"{t.drop_fraction:g}"
        out.append(f"drop d=0 -> {D}: {best} {drop:.3f} <= {frac} of {p}'s {pdrop:.3f}: "
                   f"{'met' if drop <= pdrop * t.drop_fraction + 1e-9 else 'missed'}; moonshot <= {t.drop_moonshot:.2f}: "
                   f"{'met' if drop <= t.drop_moonshot else 'missed'}")
    return out


def report(spec: Spec, root: Path, stage_name: str) -> list[dict]:
    """Write the stage's rows to its results file; with nothing measured, leave the file alone."""
    if spec.stages[stage_name].results == "figures":
        from remac_ft.studies import figures

        return figures.report(spec, root, stage_name)["rows"]
    if spec.stages[stage_name].results == "study":
        from remac_ft.studies import grid

        return grid.report(spec, root, stage_name)["rows"]
    if spec.stages[stage_name].results == "cells":
        res = report_cells(spec, root)
        return [r for r in (res or {}).get("rows", []) if r["stage"] == stage_name]
    rows = collect(spec, root, stage_name)
    if not rows:  # nothing measured here or recorded: keep the committed results as they are
        return rows
    st = spec.stages[stage_name]
    path = results_path(spec, root, st)
    if st.results == "comparison":
        merge_rows(rows, command(spec, stage_name), path=path,
                   owned={"variant": spec.setups[st.setup].variant, "stage": stage_name})
    else:
        write_json(path, {"command": command(spec, stage_name), "note": st.note, "rows": rows})
    return rows


# ----------------------------------------------------------------------------- `cells` stages

_KEY = ("task", "variant", "policy", "method", "stage", "eval_seed", "seeds", "run", "action_noise_std")


def collect_cells(spec: Spec, root: Path) -> tuple[list[dict], list[str]]:
    """The rows of every `cells` stage (one per evaluated (run, method, d, h), one per (stage,
    run, tag, method, d) with h = "mean" pooling its evaluations' h) and the stages they come from."""
    from remac_ft.execution.metrics import mean_over_horizons
    from remac_ft.studies.cells import eval_results, recorded_eval

    rows, done = [], []
    groups: dict[tuple, tuple[dict, list[dict]]] = {}
    for name, st in spec.stages.items():
        for ev in st.evals:
            res = eval_results(spec, root, st, ev)
            if res is not None:
                b = spec.bases[ev.run]
                key = {"task": res["task"]["name"], "variant": ev.run + (f"+{ev.tag}" if ev.tag else ""),
                       "policy": res["policies"]["base"], "method": ev.method, "stage": name,
                       "eval_seed": st.eval_seed, "seeds": [b.seed], "run": b.run_dir,
                       "action_noise_std": res["config"]["action_noise_std"]}
                cells = [c for c in res["cells"] if c["method"] == ev.method]
                new = [{**key, "d": c["delay"], "h": c["horizon"], "success": c["success_rate"],
                        "ci_low": c["success_ci"][0], "ci_high": c["success_ci"][1], "episodes": c["episodes"],
                        "switch_change": c.get("switch_change")} for c in cells]
            else:
                new = recorded_eval(spec, root, st, ev)
                if not new:
                    continue
                key = {k: new[0][k] for k in _KEY}
            if name not in done:
                done.append(name)
            rows += new
            groups.setdefault((name, ev.run, ev.tag, ev.method, ev.delay), (key, []))[1].extend(new)
    for (_, _, _, _, d), (key, cells) in groups.items():
        m = mean_over_horizons(cells)
        rows.append({**key, "d": d, "h": "mean", "horizons": sorted(c["h"] for c in cells),
                     "success": m["success_rate"], "ci_low": m["success_ci"][0], "ci_high": m["success_ci"][1],
                     "episodes": m["episodes"], "switch_change": m.get("switch_change")})
    return rows, done


def base_command(spec: Spec, base: str) -> str:
    b = spec.bases[base]
    if b.base_from:
        return f"ln -s ../{Path(spec.bases[b.base_from].run_dir).name}/base {b.run_dir}/base"
    return " ".join(["remac-ft pretrain", f"recipe={b.recipe}", *b.overrides, f"seed={b.seed}", f"run_dir={b.run_dir}"])


def report_cells(spec: Spec, root: Path) -> dict | None:
    """Write RESULTS/NAME.json from every `cells` stage; its recorded commands (``pretrain``,
    ``finetune``: what made each run) are kept, and those of runs it lacks are added."""
    import json

    from remac_ft.execution.report import atomic_write
    from remac_ft.studies.cells import results_path
    from remac_ft.studies.spec import EVAL_SEEDS

    stages = [s for s in spec.stages.values() if s.results == "cells"]
    if not stages:
        return None
    rows, done = collect_cells(spec, root)
    if not rows:
        return None
    path = results_path(spec, root, stages[0])
    old = json.loads(path.read_text()) if path.exists() else {}
    used = list(dict.fromkeys(ev.run for s in stages for ev in s.evals))
    pretrain = {**old.get("pretrain", {}), **{b: base_command(spec, b) for b in used if b not in old.get("pretrain", {})}}
    finetune = {**old.get("finetune", {}), **{b: " ".join(["remac-ft fit", f"recipe={spec.bases[b].recipe}",
                                                            *spec.bases[b].overrides, *spec.bases[b].finetune,
                                                            f"seed={spec.bases[b].seed}",
                                                            f"run_dir={spec.bases[b].run_dir}"])
                                              for b in used if spec.bases[b].finetune and b not in old.get("finetune", {})}}
    prefix = stages[0].command or f"remac-ft study run {spec.name} stage="
    cmd = prefix + (" " if stages[0].command else "") + (" " if stages[0].command else ",").join(done)
    res = {"command": cmd, "status": old.get("status", "pilot"), "pretrain": pretrain, "finetune": finetune,
           "validation_eval_seed": EVAL_SEEDS["validation"], "test_eval_seed": EVAL_SEEDS["test"], "rows": rows}
    atomic_write(path, json.dumps(res, indent=1) + "\n")
    return res


def markdown_cells(res: dict) -> str:
    lines = ["| run | variant | method | d | h | success [95% Wilson] | episodes |", "|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        lines.append(f"| {r['run']} | {r['variant']} | {r['method']} | {r['d']} | {r['h']} | "
                     f"{r['success']:.2f} [{r['ci_low']:.2f}, {r['ci_high']:.2f}] | {r['episodes']} |")
    return "\n".join(lines)
