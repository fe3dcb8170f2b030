"""The scheduler: run a study's missing jobs on an executor until none is left.

Each round it rescans what is done (the disk and the committed results file are the only
state: a crashed or killed job left no checkpoint or results, so it is missing again and
rerun; a finished one is never rerun), picks the jobs that are still needed (a finetune or a
base only while an evaluation that needs it is missing) and whose inputs are done, claims
each (``claims``) and submits it. A job that another engine holds is left to it; a job that
failed here is not retried in this run (the error is reported at the end).

Finished jobs append their wall time to ``<runs>/study_log/<study>.jsonl``, from which
``status`` estimates the CPU-hours left.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from remac_ft.studies.cells import is_done, todo_horizons
from remac_ft.studies.claims import Claims
from remac_ft.studies.graph import Job, all_jobs, command_args
from remac_ft.studies.spec import Spec

POLL_S = 5.0


@dataclass
class Outcome:
    ran: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)  # done before this run


def claims_for(spec: Spec, root: Path) -> Claims:
    return Claims(Path(root) / spec.runs / "claims")


def log_path(spec: Spec, root: Path) -> Path:
    return Path(root) / spec.runs / "study_log" / f"{spec.name}.jsonl"


def needed(spec: Spec, root: Path, jobs: list[Job]) -> tuple[list[Job], set[str]]:
    """The jobs still to run (a base or finetune only for a missing evaluation) and the done keys."""
    done = {j.key for j in jobs if is_done(spec, root, j)}
    by_key = {j.key: j for j in jobs}
    want: set[str] = set()
    for j in jobs:
        if j.kind == "eval" and j.key not in done:
            stack = [j.key]
            while stack:
                k = stack.pop()
                if k in want or k in done:
                    continue
                want.add(k)
                stack += list(by_key[k].deps)
    return [j for j in jobs if j.key in want], done


def _cpus(job: Job) -> int:
    return 1


def run(spec: Spec, root: Path, executor, stages: list[str] | None = None, rows: set[str] | None = None,
        seeds: set[int] | None = None, poll_s: float = POLL_S, gpus: float = 0, log=print) -> Outcome:
    """Run the missing jobs of ``stages`` (default all), only of these rows / training seeds if given."""
    every = {j.key: j for j in all_jobs(spec, stages)}
    keep = {j.key for j in every.values() if j.kind == "eval" and (seeds is None or j.seed in seeds)
            and (rows is None or j.row is None or j.row.method in rows)}
    stack = list(keep)
    while stack:  # and every job they need (an expert's seed is not a training seed)
        for d in every[stack.pop()].deps:
            if d not in keep:
                keep.add(d)
                stack.append(d)
    jobs = [j for j in every.values() if j.key in keep]
    claims = claims_for(spec, root)
    out = Outcome()
    running: set[str] = set()
    first = True
    try:
        while True:
            todo, done = needed(spec, root, jobs)
            if first:
                out.skipped = [j.key for j in jobs if j.key in done]
                first = False
            for j in todo:  # deps come first: one pass blocks everything downstream of a failure
                bad = next((d for d in j.deps if d in out.failed), None)
                if bad is not None and j.key not in out.failed:
                    out.failed[j.key] = f"not run: it needs {bad}, which failed"
            todo = [j for j in todo if j.key not in out.failed and j.key not in running]
            for j in todo:
                if len(running) >= executor.slots:
                    break
                if not all(d in done for d in j.deps):
                    continue
                if not claims.take(j.key):
                    continue
                if is_done(spec, root, j):  # finished by another engine between the scan and the claim
                    claims.release(j.key)
                    continue
                payload = command_args(spec, root, j, todo_horizons(spec, root, j) if j.kind == "eval" else None)
                what = {"base": "remac-ft pretrain", "finetune": "remac-ft fit", "eval": "remac-ft eval",
                        "expert": f"remac-ft kinetix train-expert seed={payload.get('seed')} with",
                        "demos": "remac-ft kinetix demos with",
                        "link": f"ln -s {payload.get('base')} {payload.get('run')}/base"}[payload["kind"]]
                log(f"[{j.kind}] {j.key}: {what} " + " ".join(payload["args"]))
                executor.submit(payload, cpus=_cpus(j), gpus=gpus if j.kind != "eval" else 0)
                running.add(j.key)
            if not running and not [j for j in todo if j.key not in out.failed]:
                return out
            finished = executor.wait(poll_s) if running else (time.sleep(poll_s) or [])
            for key, res, err in finished:
                running.discard(key)
                claims.release(key)
                if err is not None:
                    out.failed[key] = f"{type(err).__name__}: {err}"
                    log(f"[failed] {key}: {out.failed[key]}")
                    continue
                out.ran.append(key)
                kind = next(j.kind for j in jobs if j.key == key)
                f = log_path(spec, root)
                f.parent.mkdir(parents=True, exist_ok=True)
                with open(f, "a") as fh:
                    fh.write(json.dumps({"key": key, "kind": kind, "wall_s": round(res["wall_s"], 2), "cpus": 1,
                                         "time": time.time()}) + "\n")
    finally:
        claims.release_all()
        executor.close()


def status(spec: Spec, root: Path, stages: list[str] | None = None) -> dict:
    """done / running / missing jobs per stage, and the CPU-hours left (mean wall time of the
    finished jobs of each kind, from this study's log; None for a kind none finished of)."""
    claims = claims_for(spec, root)
    walls: dict[str, list[float]] = {}
    f = log_path(spec, root)
    if f.exists():
        for line in f.read_text().splitlines():
            if line.strip():
                e = json.loads(line)
                walls.setdefault(e["kind"], []).append(float(e["wall_s"]) * int(e.get("cpus", 1)))
    out = {}
    for s in stages or list(spec.stages):
        jobs = all_jobs(spec, [s])
        todo, done = needed(spec, root, jobs)
        running = [j.key for j in todo if claims.holder(j.key) is not None]
        missing = [j for j in todo if j.key not in running]
        left, unknown = 0.0, 0
        for j in todo:
            if walls.get(j.kind):
                left += sum(walls[j.kind]) / len(walls[j.kind])
            else:
                unknown += 1
        out[s] = {"jobs": len(jobs), "done": len(done & {j.key for j in jobs}), "running": running,
                  "not_needed": len(jobs) - len(done & {j.key for j in jobs}) - len(todo),
                  "missing": [j.key for j in missing], "cpu_hours_left": round(left / 3600, 2),
                  "cpu_s_left": left,
                  "jobs_without_estimate": unknown}
    return out
