"""Grid stages (the REMAC study's form): rows (a finetuned variant x an eval method) over a
delay grid at one h, on one recipe and base. Their jobs, what is done, and their reports
(``RESULTS/study_<stage>.json``, ``.md``, ``.png``; the rows named in ``comparison`` also go to
``method_comparison.json``, training seeds pooled).

Where things are: the base is ``runs/<recipe>/base`` (a ``base_variants`` tag:
``runs/bench/<recipe>/base_<tag>/base``, its overrides reaching the pretraining and every
finetune of that base); a variant is ``runs/bench/<recipe>[/base_<tag>]/<variant>_s<seed>/remac``
with ``base`` linked in; one evaluation per (variant, seed, eval overrides) group of rows goes to
``.../eval_<hash>/`` with a ``study.json`` naming its settings, so a cell measured by any stage
with the same settings is reused. A cell counts as done on disk, or when the committed
``study_<stage>.json`` records it (a fresh checkout has no runs/).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from remac_ft.studies.spec import GridRow, GridStage, Spec

CELL_KEYS = ("episodes", "successes", "success_rate", "success_ci", "mean_return", "steps_to_success",
             "switch_change", "jerk", "mean_true_delay", "mean_est_delay", "eval_dir")


def bench(spec: Spec, root: Path, st: GridStage) -> Path:
    return Path(root) / "runs" / "bench" / st.recipe / (f"base_{st.base}" if st.base else "")


def base_run(spec: Spec, root: Path, st: GridStage) -> Path:
    return bench(spec, root, st) if st.base else Path(root) / "runs" / st.recipe


def variant_run(spec: Spec, root: Path, st: GridStage, variant: str, seed: int) -> Path:
    return bench(spec, root, st) / f"{variant}_s{seed}"


def settings(st: GridStage, row: GridRow) -> dict:
    return {"horizon": st.horizon, "episodes": st.episodes, "overrides": sorted(st.eval_overrides + row.eval_overrides)}


def groups(st: GridStage) -> dict[tuple, list[GridRow]]:
    """Rows that share a variant, seed and eval overrides are one evaluation."""
    out: dict[tuple, list[GridRow]] = {}
    for r in st.rows:
        out.setdefault((r.variant, r.seed, r.eval_overrides), []).append(r)
    return out


def _base_tag(st: GridStage) -> str:
    return f"{st.recipe}_{st.base}" if st.base else st.recipe


def stage_jobs(spec: Spec, name: str):
    from remac_ft.studies.graph import Job

    st = spec.stages[name]
    out: dict[str, Job] = {}
    bk = f"base_{_base_tag(st)}"
    out[bk] = Job("base", bk, stage=name)
    for (variant, seed, ov), rows in groups(st).items():
        fk = f"bench_{_base_tag(st)}_{variant}_s{seed}"
        out.setdefault(fk, Job("finetune", fk, (bk,), stage=name, seed=seed, finetune=variant))
        tag = hashlib.sha1(json.dumps([variant, seed, list(ov)]).encode()).hexdigest()[:8]
        ek = f"{name}_{variant}_s{seed}_{tag}"
        out[ek] = Job("eval", ek, (fk,), stage=name, seed=seed, finetune=variant, overrides=ov)
    return list(out.values())


def find_cells(run: Path, want: dict, root: Path) -> dict[tuple[str, int], dict]:
    """(method, d) -> figures, from every finished evaluation of ``run`` with these settings."""
    cells = {}
    for side in sorted(run.glob("eval_*/study.json")):
        if json.loads(side.read_text()) != want or not (side.parent / "results.json").exists():
            continue
        for c in json.loads((side.parent / "results.json").read_text())["by_delay"]:
            cells[(c["method"], int(c["delay"]))] = {**c, "eval_dir": str(side.parent.resolve().relative_to(Path(root).resolve()))}
    return cells


def results_path(spec: Spec, root: Path, name: str) -> Path:
    return Path(root) / spec.results_dir / f"study_{name}.json"


def recorded(spec: Spec, root: Path, name: str) -> dict[tuple, dict]:
    """(label, variant, seed, method) -> the committed row (its cells and finetune time)."""
    f = results_path(spec, root, name)
    if not f.exists():
        return {}
    return {(r["label"], r["variant"], r["seed"], r["method"]): r for r in json.loads(f.read_text()).get("rows", [])}


def _group_rows(st: GridStage, job) -> list[GridRow]:
    return groups(st)[(job.finetune, job.seed, job.overrides)]


def missing(spec: Spec, root: Path, job) -> tuple[list[str], list[int]]:
    """The methods and delays still to evaluate for an evaluation job's rows."""
    st = spec.stages[job.stage]
    rows = _group_rows(st, job)
    have = find_cells(variant_run(spec, root, st, job.finetune, job.seed), settings(st, rows[0]), root)
    rec = recorded(spec, root, job.stage)
    todo = [(r.method, d) for r in rows for d in st.delays if (r.method, d) not in have
            and str(d) not in rec.get((r.label, r.variant, r.seed, r.method), {}).get("cells", {})]
    return sorted({m for m, _ in todo}), sorted({d for _, d in todo})


def is_done(spec: Spec, root: Path, job) -> bool:
    from remac_ft.checkpoint import CONFIG_FILE

    st = spec.stages[job.stage]
    if job.kind == "base":
        return (base_run(spec, root, st) / "base" / CONFIG_FILE).exists()
    return not missing(spec, root, job)[0]  # (a finetune: cells.finetune_done)


def command_args(spec: Spec, root: Path, job) -> dict:
    from remac_ft.config.loader import load_config

    root = Path(root).resolve()
    st = spec.stages[job.stage]
    over = list(spec.base_variants.get(st.base, ()))
    if job.kind == "base":
        return {"kind": "base", "key": job.key,
                "args": [f"recipe={st.recipe}", f"run_dir={base_run(spec, root, st)}", *over]}
    run = variant_run(spec, root, st, job.finetune, job.seed)
    if job.kind == "finetune":
        args = [f"recipe={st.recipe}", f"run_dir={run}", f"seed={job.seed}", *over]
        ft = list(spec.finetunes[job.finetune])
        if any("QMAX" in o for o in ft):  # a value relative to the recipe's q_max
            q_max = load_config(args, command="fit").remac.q_max
            ft = [o.replace("QMAX", str(q_max)) for o in ft]
        return {"kind": "finetune", "key": job.key, "run": str(run), "base": str(base_run(spec, root, st) / "base"),
                "args": [*args, *ft]}
    rows = _group_rows(st, job)
    methods, delays = missing(spec, root, job)
    want = settings(st, rows[0])
    tag = hashlib.sha1(json.dumps([want, methods, delays]).encode()).hexdigest()[:10]
    out = run / f"eval_{tag}"
    return {"kind": "eval", "key": job.key, "sidecar": {"path": str(out / "study.json"), "settings": want},
            "args": [f"recipe={st.recipe}", f"ckpt={run}", f"methods={','.join(methods)}",
                     "delays=" + ",".join(map(str, delays)), f"horizons={st.horizon}", f"episodes={st.episodes}",
                     f"eval.num_envs={st.num_envs}", f"out={out}", *want["overrides"]]}


# ----------------------------------------------------------------------------- reports

def collect(spec: Spec, root: Path, name: str) -> tuple[dict, bool]:
    """The stage's results (missing cells left out) and whether any cell was measured on disk."""
    st = spec.stages[name]
    rec = recorded(spec, root, name)
    rows, fresh = [], False
    for r in st.rows:
        run = variant_run(spec, root, st, r.variant, r.seed)
        have = find_cells(run, settings(st, r), root)
        old = rec.get((r.label, r.variant, r.seed, r.method), {})
        cells = {}
        for d in st.delays:
            if (r.method, d) in have:
                cells[str(d)] = {k: have[(r.method, d)].get(k) for k in CELL_KEYS}
                fresh = True
            elif str(d) in old.get("cells", {}):
                cells[str(d)] = old["cells"][str(d)]
        wall = old.get("finetune_wall_time_s")
        if (run / "remac" / "config.json").exists() and r.method.startswith("remac"):
            wall = json.loads((run / "remac" / "config.json").read_text()).get("metrics", {}).get("wall_time_s")
        rows.append({"label": r.label, "variant": r.variant, "seed": r.seed, "method": r.method,
                     "eval_overrides": list(r.eval_overrides),
                     "finetune_wall_time_s": wall if r.method.startswith("remac") else None, "cells": cells})
    res = {"study": name, "recipe": st.recipe, "base": list(spec.base_variants.get(st.base, ())),
           "horizon": st.horizon, "delays": list(st.delays), "episodes": st.episodes,
           "eval_overrides": list(st.eval_overrides), "note": st.note,
           "variants": {v: list(spec.finetunes[v]) for v in sorted({r.variant for r in st.rows})},
           "command": st.command or f"remac-ft study run {spec.name} stage={name}", "rows": rows}
    return res, fresh


def markdown(res: dict) -> str:
    ds = res["delays"]
    lines = [f"### {res['study']}: {res['note']}", "",
             f"`{res['command']}` — recipe `{res['recipe']}`, h = {res['horizon']}, "
             f"{res['episodes']} episodes per cell" +
             (f", {' '.join(res['eval_overrides'])}" if res["eval_overrides"] else ""), "",
             "| row | " + " | ".join(f"d={d}" for d in ds) + " |", "|---|" + "---|" * len(ds)]
    for r in res["rows"]:
        cells = []
        for d in ds:
            c = r["cells"].get(str(d))
            cells.append("-" if c is None else
                         f"{c['success_rate']:.2f} [{c['success_ci'][0]:.2f}, {c['success_ci'][1]:.2f}] / {c['mean_return']:.0f}")
        lines.append(f"| {r['label']} | " + " | ".join(cells) + " |")
    lines += ["", "(success [95% Wilson] / average return)", ""]
    return "\n".join(lines)


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for r in res["rows"]:
        ds = [d for d in res["delays"] if str(d) in r["cells"]]
        if not ds:
            continue
        c = [r["cells"][str(d)] for d in ds]
        ax.plot(ds, [x["success_rate"] for x in c], marker="o", label=r["label"])
        ax.fill_between(ds, [x["success_ci"][0] for x in c], [x["success_ci"][1] for x in c], alpha=0.12)
    ax.set(xlabel="inference delay d (steps)", ylabel="success rate", ylim=(-0.02, 1.02),
           title=f"{res['recipe']}, h = {res['horizon']}, {res['episodes']} episodes / cell")
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def comparison_rows(st: GridStage, res: dict) -> list[dict]:
    """The stage's rows for method_comparison.json, training seeds pooled per (method, d)."""
    from remac_ft.studies.rows import pooled_row

    eval_seed = next((int(o.split("=")[1]) for o in st.eval_overrides if o.startswith("eval.seed=")), 0)
    policy = st.recipe.split("_")[0]
    task = st.recipe[len(policy) + 1:]
    comp = dict(st.comparison)
    out = []
    for method in dict.fromkeys(comp.values()):
        rows = [r for r in res["rows"] if comp.get(r["label"]) == method]
        for d in st.delays:
            cells = [(r["seed"], r["cells"][str(d)]) for r in rows if str(d) in r["cells"]]
            if cells:
                out.append({**pooled_row(cells, task=task, variant=st.variant, policy=policy, method=method,
                                         d=d, h=st.horizon), "eval_seed": eval_seed, "command": res["command"]})
    return out


def report(spec: Spec, root: Path, name: str) -> dict:
    """study_<stage>.json and .md (and .png when a cell was measured here); its comparison rows."""
    from remac_ft.execution.report import atomic_write, write_json
    from remac_ft.studies.rows import merge_rows

    res, fresh = collect(spec, root, name)
    out = Path(root) / spec.results_dir
    write_json(out / f"study_{name}.json", res)
    atomic_write(out / f"study_{name}.md", markdown(res))
    if fresh:  # the committed plot already shows the committed cells
        plot(res, out / f"study_{name}.png")
    st = spec.stages[name]
    if st.comparison and any(r["cells"] for r in res["rows"]):
        merge_rows(comparison_rows(st, res), res["command"], path=out / spec.comparison_file)
    return res
