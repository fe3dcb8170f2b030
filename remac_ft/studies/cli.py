"""``remac-ft study run|status|report NAME [key=value ...]``: the command line of the study engine."""

from __future__ import annotations

import difflib
import sys
from pathlib import Path

from remac_ft.studies.spec import Spec, SpecError, load

HELP = """\
usage: remac-ft study run NAME [stage=S,...] [executor=local|ray] [jobs=N] [address=auto|ray://HOST:PORT]
                              [rows=M,...] [seeds=0,1] [gpus=G]
       remac-ft study status NAME [stage=S,...]
       remac-ft study report NAME [stage=S,...]

A study is studies/NAME.yaml (remac_ft/studies/spec.py documents the layout): setups, rows,
cells and reports. `run` runs the jobs still missing (bases, finetunes, evaluations; what is on
disk or in the committed results file is done) and rewrites the results; `status` counts the
jobs done / running / missing and the CPU-hours left (estimated from the finished jobs);
`report` only rebuilds the results files and prints the tables.

keys:
  stage=S,...      only these stages (default: every stage)
  executor=local   a process pool of jobs=N processes (default: the cores), one torch thread each
  executor=ray     each job a Ray task (pip install 'remac-ft[ray]'); address=auto joins a running
                   cluster (default), address=ray://HOST:PORT a remote one, address=local starts one
                   here. Every node must see the repository and runs/ at the same path (a shared
                   filesystem); a job lost with its node is rerun by the next `study run`.
  rows=M,...       only the evaluations of these rows (the methods as the results name them)
  seeds=0,1        only the jobs of these training seeds
  gpus=G           GPUs each training job declares (Ray; evaluations declare none)

Two `study run` of one study (here or on other machines sharing runs/) share its jobs: each
job is claimed (runs/.../claims) and never run twice.

examples:
  remac-ft study status method_comparison
  remac-ft study run method_comparison stage=flow_dyn jobs=2
  remac-ft study report method_comparison
"""

KEYS = ("stage", "executor", "jobs", "address", "rows", "seeds", "gpus")


def _options(args: list[str], spec: Spec) -> dict:
    opts: dict = {}
    for a in args:
        k, eq, v = a.partition("=")
        if not eq:
            raise SpecError(f"expected key=value, got {a!r} (keys: {', '.join(KEYS)})")
        if k not in KEYS:
            near = difflib.get_close_matches(k, KEYS, n=1)
            raise SpecError(f"unknown key '{k}'{f'; did you mean {near[0]}?' if near else ''} (keys: {', '.join(KEYS)})")
        opts[k] = v
    stages = [s for s in opts.get("stage", "").split(",") if s]
    for s in stages:
        if s not in spec.stages:
            near = difflib.get_close_matches(s, list(spec.stages), n=1)
            raise SpecError(f"study {spec.name} has no stage '{s}'{f'; did you mean {near[0]}?' if near else ''} "
                            f"(stages: {', '.join(spec.stages)})")
    opts["stage"] = stages or None
    try:
        opts["jobs"] = int(opts["jobs"]) if "jobs" in opts else None
        opts["gpus"] = float(opts.get("gpus", 0))
        opts["seeds"] = {int(s) for s in opts["seeds"].split(",")} if "seeds" in opts else None
    except ValueError as e:
        raise SpecError(f"jobs= and seeds= take integers, gpus= a number: {e}") from None
    if opts["jobs"] is not None and opts["jobs"] < 1:
        raise SpecError(f"jobs={opts['jobs']}: expected at least 1")
    opts["rows"] = set(opts["rows"].split(",")) if "rows" in opts else None
    known = {r.method for st in spec.stages.values() for r in getattr(st, "rows", ())}
    bad = sorted((opts["rows"] or set()) - known)
    if bad:
        raise SpecError(f"unknown row(s) {bad} for rows=; rows: {', '.join(sorted(known))}")
    if opts.get("executor", "local") not in ("local", "ray"):
        raise SpecError(f"executor={opts['executor']}: expected local or ray")
    return opts


def _print_report(spec: Spec, root: Path, stages: list[str]) -> None:
    from remac_ft.studies.report import markdown, markdown_cells, report, report_cells, targets

    if any(spec.stages[s].results == "cells" for s in stages):  # one file for all of them
        res = report_cells(spec, root)
        print(markdown_cells(res or {"rows": []}))
    for s in [s for s in stages if spec.stages[s].results == "figures"]:
        import json

        from remac_ft.studies import figures

        print(json.dumps(figures.report(spec, root, s)["projection"], indent=1))
    for s in [s for s in stages if spec.stages[s].results == "study"]:
        from remac_ft.studies import grid

        print(grid.markdown(grid.report(spec, root, s)))
    for s in [s for s in stages if spec.stages[s].results in ("comparison", "own")]:
        rows = report(spec, root, s)
        print(f"## {s}\n{markdown(rows, spec.stages[s].episodes)}")
        if spec.targets is not None and spec.stages[s].results == "comparison" and rows:
            # over every row of the file on this stage's variant, policy and eval seed (the
            # peers a stage is checked against may be another stage's or study's rows)
            import json

            from remac_ft.studies.cells import results_path

            key = {k: rows[0][k] for k in ("variant", "policy", "eval_seed")}
            pool = [r for r in json.loads(results_path(spec, root, spec.stages[s]).read_text())["rows"]
                    if all(r.get(k) == v for k, v in key.items())]
            print("\n".join(targets(pool, spec.targets)))
    if spec.select is not None and set(spec.select.stages) & set(stages):
        from remac_ft.studies import select
        from remac_ft.studies.report import collect

        res = select.report(spec, root, collect)
        print(f"## auto over {', '.join(spec.select.stages)}\n" +
              (select.markdown(res) if res else f"nothing measured yet ({spec.select.reference} has no rows)"))


def main(argv: list[str], root: Path = Path(".")) -> int:
    if not argv or argv[0] in ("-h", "--help") or any(a in ("-h", "--help") for a in argv):
        sys.stdout.write(HELP)
        return 0 if argv else 2
    sub, rest = argv[0], argv[1:]
    if sub not in ("run", "status", "report"):
        raise SpecError(f"unknown study command '{sub}' (use run, status or report; `remac-ft study --help`)")
    if not rest:
        raise SpecError(f"`remac-ft study {sub}` needs the study's NAME (a studies/NAME.yaml)")
    spec = load(rest[0], root)
    opts = _options(rest[1:], spec)
    stages = opts["stage"] or list(spec.stages)
    if sub == "status":
        from remac_ft.studies.engine import status

        total = 0.0
        for s, st in status(spec, root, stages).items():
            total += st["cpu_hours_left"]
            est = f"{st['cpu_hours_left']:.2f} CPU-hours left" + (
                f" (+ {st['jobs_without_estimate']} jobs of a kind none finished of yet)" if st["jobs_without_estimate"] else "")
            skip = f" ({st['not_needed']} not needed: their evaluations are recorded)" if st["not_needed"] else ""
            print(f"{s}: {st['done']}/{st['jobs']} done{skip}, {len(st['running'])} running, {len(st['missing'])} missing; "
                  f"{est}")
            for k in st["running"]:
                print(f"  running  {k}")
            for k in st["missing"]:
                print(f"  missing  {k}")
        print(f"total: {total:.2f} CPU-hours left (estimated from the finished jobs' wall times)")
        return 0
    if sub == "run":
        from remac_ft.studies.engine import run
        from remac_ft.studies.executors import make

        ex = make(opts.get("executor", "local"), opts["jobs"], opts.get("address"))
        out = run(spec, root, ex, stages, rows=opts["rows"], seeds=opts["seeds"], gpus=opts["gpus"])
        print(f"study {spec.name}: ran {len(out.ran)} jobs, {len(out.skipped)} were done already, {len(out.failed)} failed")
        _print_report(spec, root, stages)
        for k, e in out.failed.items():
            print(f"error: job {k} failed: {e}", file=sys.stderr)
        return 1 if out.failed else 0
    _print_report(spec, root, stages)
    return 0
