"""What is measured: a (row, training seed, d, h) cell found in an evaluation on disk (any
``eval_*/*/results.json`` under the row's run, made with the stage's settings), else in the
committed results file's rows (``per_seed`` holds each seed's success over the stage's
episodes). A machine starts with an empty ``runs/``: the committed rows let it skip what an
earlier machine measured, and the finetunes only those cells needed.
"""

from __future__ import annotations

import json
from pathlib import Path

from functools import lru_cache

from remac_ft.checkpoint import CONFIG_FILE
from remac_ft.remac.plan import finetune_outputs, is_trained
from remac_ft.studies.graph import Job, base_run, command_args, eval_dir, horizons, row_run
from remac_ft.studies.spec import Eval, Row, Spec, SpecError, Stage

_CACHE: dict[Path, tuple[float, dict]] = {}
_RECORDED: dict[tuple[Path, str], tuple[float, dict]] = {}


def results_path(spec: Spec, root: Path, stage: Stage) -> Path:
    """The committed results file a stage's rows go to."""
    d = Path(root) / spec.results_dir
    if stage.results == "cells":
        return d / f"{spec.name}.json"
    return d / spec.comparison_file if stage.results == "comparison" else d / f"{spec.name}_{stage.name}.json"


def _results(run: Path) -> list[dict]:
    out = []
    for f in sorted(run.glob("eval_*/*/results.json")):
        m = f.stat().st_mtime
        if f not in _CACHE or _CACHE[f][0] != m:
            _CACHE[f] = (m, json.loads(f.read_text()))
        out.append(_CACHE[f][1])
    return out


def _init(row: Row) -> str | None:
    return next((o.split("=", 1)[1] for o in row.sampling if o.startswith("sampling.init=")), None)


# evaluation keys whose value changes what a harness method does, with the value an evaluation
# that did not record them ran at: a row's evaluation must match them both ways (a gated VLASH
# row must not take the plain VLASH row's cells, nor the other way round)
STRATEGY_KEYS = {"eval.vlash_from": ("vlash_from", 0), "eval.min_delay": ("min_delay", 0)}


def _strategy_match(row: Row, config: dict) -> bool:
    set_ = dict(o.split("=", 1) for o in row.sampling if "=" in o)
    for key, (name, default) in STRATEGY_KEYS.items():
        if str(set_.get(key, default)) != str(config.get(name, default)):
            return False
    return True


def recorded_cells(spec: Spec, root: Path, stage: Stage) -> dict[tuple[str, int, int, int], dict]:
    """(method, training seed, d, h) -> cell, rebuilt from the stage's rows in its results file."""
    path = results_path(spec, root, stage)
    if not path.exists():
        return {}
    setup = spec.setups[stage.setup]
    mtime, key = path.stat().st_mtime, (path, stage.name)
    if _RECORDED.get(key, (None,))[0] != mtime:
        out = {}
        for r in json.loads(path.read_text()).get("rows", []):
            if (r.get("stage") != stage.name or r["h"] == "mean" or r.get("eval_seed") != stage.eval_seed
                    or r.get("variant") != setup.variant or r.get("policy") != setup.policy
                    or int(r["episodes"]) != stage.episodes * len(r["seeds"])):
                continue
            for s, rate in r["per_seed"].items():
                k = round(float(rate) * stage.episodes)
                out[(r["method"], int(s), int(r["d"]), int(r["h"]))] = {
                    "method": r.get("harness"), "delay": int(r["d"]), "horizon": int(r["h"]),
                    "episodes": stage.episodes, "successes": k, "success_rate": k / stage.episodes, "recorded": True}
        _RECORDED[key] = (mtime, out)
    return _RECORDED[key][1]


def on_disk(spec: Spec, root: Path, stage: Stage, row: Row, seed: int, d: int, h: int) -> dict | None:
    noise = spec.setups[stage.setup].noise
    for res in _results(row_run(spec, root, stage, row, seed)):
        c = res["config"]
        if (c["episodes"] != stage.episodes or c["seed"] != stage.eval_seed
                or abs(float(c["action_noise_std"]) - noise) > 1e-9 or not c.get("stop_on_success")):
            continue
        if _init(row) is not None and c.get("init") != _init(row):
            continue
        if not _strategy_match(row, c):
            continue
        for cell in res["cells"]:
            if cell["method"] == row.harness and cell["delay"] == d and cell["horizon"] == h:
                return cell
    return None


def find_cell(spec: Spec, root: Path, stage: Stage, row: Row, seed: int, d: int, h: int) -> dict | None:
    """The measured cell, on disk first, else the one the committed results file recorded."""
    cell = on_disk(spec, root, stage, row, seed, d, h)
    return cell if cell is not None else recorded_cells(spec, root, stage).get((row.method, seed, d, h))


def todo_horizons(spec: Spec, root: Path, job: Job) -> list[int] | None:
    st = spec.stages[job.stage]
    if st.results != "comparison" and st.results != "own":
        return None  # a cells or grid stage's evaluation knows its own cells
    return [h for h in horizons(spec, st, job.d, job.row, job.seed)
            if find_cell(spec, root, st, job.row, job.seed, job.d, h) is None]


def _json(path: Path) -> dict:
    """A results file, parsed once per modification (the engine asks every round)."""
    m = path.stat().st_mtime
    if path not in _CACHE or _CACHE[path][0] != m:
        _CACHE[path] = (m, json.loads(path.read_text()))
    return _CACHE[path][1]


def _rows_of(path: Path) -> list[dict]:
    return _json(path).get("rows", [])


def eval_results(spec: Spec, root: Path, stage: Stage, ev: Eval) -> dict | None:
    """A `cells` stage's evaluation as its folder holds it (None: not measured yet). The folder
    (RUN/eval_ds/<stage>_<eval>) is named by stage and cell, not by spec: one made by another
    spec's stage of the same name with other settings is refused, never counted as this one."""
    f = eval_dir(spec, root, stage.name, ev) / "results.json"
    if not f.exists():
        return None
    res = _json(f)
    cfg, want = res.get("config", {}), {"seed": stage.eval_seed, "episodes": stage.episodes}
    got = {k: cfg.get(k) for k in want}
    if got != want or ev.method not in res.get("methods", []) or ev.delay not in res.get("delays", []):
        raise SpecError(f"{spec.name}: stage {stage.name}: {f.parent} holds an evaluation made with other settings "
                        f"({got}, methods {res.get('methods')}, delays {res.get('delays')}; this stage needs {want}, "
                        f"{ev.method}, d={ev.delay}), likely by another spec's stage of the same name; rename this "
                        f"stage or move that folder away")
    return res


def recorded_eval(spec: Spec, root: Path, stage: Stage, ev: Eval) -> list[dict]:
    """A `cells` stage's evaluation as the committed file's per-h rows record it (file order)."""
    path = results_path(spec, root, stage)
    if not path.exists():
        return []
    variant = ev.run + (f"+{ev.tag}" if ev.tag else "")
    return [r for r in _rows_of(path) if r.get("stage") == stage.name and r.get("variant") == variant
            and r["method"] == ev.method and r["d"] == ev.delay and r["h"] != "mean" and r["h"] in ev.horizons
            and r.get("eval_seed") == stage.eval_seed and r.get("episodes") == stage.episodes]


@lru_cache(maxsize=4096)
def job_config(args: tuple[str, ...]):
    """A training job's config (cached: what is done is asked every round)."""
    from remac_ft.config.loader import load_config

    return load_config(list(args), command="fit")


def finetune_done(payload: dict) -> bool:
    """A finetune job with every output its method writes (``remac_ft.remac.plan``): RUN/remac,
    RUN/ttrtc, RUN/vlash, RUN/a2c2/<on>, and with remac.a2c2=true the head after the finetune."""
    return all(is_trained(p) for p in finetune_outputs(job_config(tuple(payload["args"])), payload["run"]))


def kinetix_done(payload: dict) -> bool:
    """An expert at its final checkpoint (kinetix.expert_steps); demonstrations all recorded."""
    from remac_ft.kinetix import pipeline

    cfg = job_config(tuple(payload["args"]))
    return pipeline.expert_done(cfg, payload["seed"]) if payload["kind"] == "expert" else pipeline.demos_done(cfg)


def is_done(spec: Spec, root: Path, job: Job) -> bool:
    """Experts, demonstrations, bases and finetunes whose files are written; an evaluation with
    every cell measured."""
    if job.kinetix:
        return kinetix_done(command_args(spec, root, job))
    if job.kind == "finetune":
        return finetune_done(command_args(spec, root, job))
    if job.stage and spec.stages[job.stage].results == "study":
        from remac_ft.studies import grid

        return grid.is_done(spec, root, job)
    if job.kind == "base":
        return (base_run(spec, root, job.base) / "base" / CONFIG_FILE).exists()
    if job.ev is not None:
        st = spec.stages[job.stage]
        return eval_results(spec, root, st, job.ev) is not None or bool(recorded_eval(spec, root, st, job.ev))
    return not todo_horizons(spec, root, job)
