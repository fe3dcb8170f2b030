"""A stage of a spec expanded into jobs (Kinetix experts -> demonstrations -> base -> finetune
-> evaluation), where each writes, and the arguments each one's command takes
(``remac-ft kinetix train-expert``, ``kinetix demos``, ``pretrain``, ``fit``, ``eval``).

A job is named by a key unique in the spec (also its claim file's name): ``expert_<KINETIX>_s<S>``,
``demos_<KINETIX>``, ``base_<BASE>``, ``<setup runs>_<finetune>_s<seed>``,
``<stage>_<row>_s<seed>_d<d>``. Experts, demonstrations, bases and finetunes are shared by
every stage that needs them; an evaluation belongs to its stage.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from remac_ft.studies.spec import Eval, Row, Spec, Stage

#: the order evaluation jobs run in: the largest delay and d = 0 first (what a table needs most)
DELAY_ORDER = (4, 0, 2, 3, 1)


@dataclass(frozen=True)
class Job:
    kind: str  # "expert" | "demos" | "base" | "finetune" | "eval"
    key: str
    deps: tuple[str, ...] = ()
    stage: str = ""
    seed: int = 0
    base: str = ""  # a key of spec.bases
    finetune: str = ""  # a key of spec.finetunes
    row: Row | None = None
    d: int = 0
    ev: Eval | None = None  # an evaluation of a `cells` stage
    overrides: tuple[str, ...] = ()  # a grid stage's evaluation: its rows' eval overrides
    kinetix: str = ""  # an expert or demos job: a key of spec.kinetix (seed: the expert's)


def base_run(spec: Spec, root: Path, base: str) -> Path:
    return Path(root) / spec.bases[base].run_dir


def finetune_run(spec: Spec, root: Path, setup: str, finetune: str, seed: int) -> Path:
    return Path(root) / spec.runs / spec.setups[setup].runs / f"{finetune}_s{seed}"


def row_run(spec: Spec, root: Path, stage: Stage, row: Row, seed: int) -> Path:
    if row.finetune:
        return finetune_run(spec, root, stage.setup, row.finetune, seed)
    return base_run(spec, root, spec.setups[stage.setup].base_of(seed))


def horizons(spec: Spec, stage: Stage, d: int, row: Row | None = None, seed: int | None = None) -> list[int]:
    """The h evaluated at d: every valid h (h <= P - d, P the setup's chunk), or the stage's
    subset, or h = d only for a row's ``hd_seeds`` (except d = 0 for its ``d0_seeds``)."""
    hs = list(range(max(1, d), spec.setups[stage.setup].chunk - d + 1))
    if row is not None and row.seeds and seed not in row.seeds:
        return []
    if row is not None and (seed in row.hd_seeds or d in row.hd_delays) and not (d == 0 and seed in row.d0_seeds):
        hs = [h for h in hs if h == d]
    return [h for h in hs if not stage.cells or (d, h) in stage.cells]


def _base_key(base: str) -> str:
    return f"base_{base}"


def _finetune_key(spec: Spec, setup: str, finetune: str, seed: int) -> str:
    return f"{spec.setups[setup].runs}_{finetune}_s{seed}"


def eval_dir(spec: Spec, root: Path, stage_name: str, ev: Eval) -> Path:
    """Where a `cells` stage's evaluation writes: RUN/eval_ds/<stage>_<name>/."""
    return base_run(spec, root, ev.run) / "eval_ds" / f"{stage_name}_{ev.name()}"


def _kinetix_jobs(spec: Spec, name: str, out: dict[str, "Job"]) -> str:
    """A Kinetix pipeline's jobs (an expert a seed, then the demonstrations); returns the last's key."""
    experts = []
    for s in spec.kinetix[name].expert_seeds:
        experts.append(f"expert_{name}_s{s}")
        out.setdefault(experts[-1], Job("expert", experts[-1], seed=s, kinetix=name))
    key = f"demos_{name}"
    out.setdefault(key, Job("demos", key, tuple(experts), kinetix=name))
    return key


def _base_job(spec: Spec, base: str, out: dict[str, "Job"]) -> str:
    """The job that pretrains ``base`` (after the base it links or the demonstrations it needs)."""
    b = spec.bases[base]
    deps = (_base_job(spec, b.base_from, out),) if b.base_from else ()
    if b.kinetix:
        deps += (_kinetix_jobs(spec, b.kinetix, out),)
    key = _base_key(base)
    out.setdefault(key, Job("base", key, deps, base=base, seed=b.seed))
    return key


def _base_jobs(spec: Spec, base: str, out: dict[str, "Job"]) -> str:
    """The jobs that make ``base`` (and its own finetune, if any); returns the last one's key."""
    b = spec.bases[base]
    key = _base_job(spec, base, out)
    if b.finetune:
        fk = f"remac_{base}"
        out.setdefault(fk, Job("finetune", fk, (key,), base=base, seed=b.seed))
        return fk
    return key


def _eval_stage_jobs(spec: Spec, stage_name: str) -> list[Job]:
    out: dict[str, Job] = {}
    for ev in spec.stages[stage_name].evals:
        dep = _base_jobs(spec, ev.run, out)
        key = f"{stage_name}_{ev.run}_{ev.name()}"
        out[key] = Job("eval", key, (dep,), stage=stage_name, seed=spec.bases[ev.run].seed, base=ev.run, d=ev.delay,
                       ev=ev)
    return list(out.values())


def stage_jobs(spec: Spec, stage_name: str) -> list[Job]:
    """The stage's jobs in priority order, every job after the jobs it needs."""
    st = spec.stages[stage_name]
    if st.results == "figures":
        return []  # measurements: made by their own commands (benchmarks/kinetix_pilot.py)
    if st.results == "study":
        from remac_ft.studies import grid

        return grid.stage_jobs(spec, stage_name)
    if st.evals:
        return _eval_stage_jobs(spec, stage_name)
    setup = spec.setups[st.setup]
    out: dict[str, Job] = {}
    for d in sorted({d for r in st.rows for d in r.delays}, key=lambda d: (DELAY_ORDER + (d,)).index(d)):
        for seed in st.seeds:
            base = setup.base_of(seed)
            for row in st.rows:
                if d not in row.delays or not horizons(spec, st, d, row, seed):
                    continue
                bk = dep = _base_job(spec, base, out)
                if row.finetune:
                    fk = _finetune_key(spec, st.setup, row.finetune, seed)
                    out.setdefault(fk, Job("finetune", fk, (bk,), stage=stage_name, seed=seed, base=base,
                                           finetune=row.finetune))
                    dep = fk
                ek = f"{stage_name}_{row.method.replace('+', '_')}_s{seed}_d{d}"
                out[ek] = Job("eval", ek, (dep,), stage=stage_name, seed=seed, base=base, row=row, d=d)
    return list(out.values())


def all_jobs(spec: Spec, stages: list[str] | None = None) -> list[Job]:
    """Every job of the given stages (default all), each once."""
    out: dict[str, Job] = {}
    for s in stages or list(spec.stages):
        for j in stage_jobs(spec, s):
            out.setdefault(j.key, j)
    return list(out.values())


# ----------------------------------------------------------------------------- the commands of jobs

def base_data(spec: Spec, root: Path, base: str) -> list[str]:
    """A base's data keys from the Kinetix pipeline it names (none otherwise)."""
    b = spec.bases[base]
    return spec.kinetix[b.kinetix].args(root) if b.kinetix else []


def command_args(spec: Spec, root: Path, job: Job, todo: list[int] | None = None) -> dict:
    """What a worker runs: plain data (no spec), so any process or Ray node can run it."""
    root = Path(root).resolve()
    if job.kinetix:  # an expert (its seed) or the demonstrations: the pipeline's keys on its recipe
        kx = spec.kinetix[job.kinetix]
        return {"kind": job.kind, "key": job.key, "seed": job.seed,
                "args": [f"recipe={kx.recipe}", *kx.overrides, *kx.args(root)]}
    if job.stage and spec.stages[job.stage].results == "study":
        from remac_ft.studies import grid

        return grid.command_args(spec, root, job)
    b = spec.bases.get(job.base)
    if job.kind == "base" and b.base_from:
        return {"kind": "link", "key": job.key, "run": str(root / b.run_dir),
                "base": str(base_run(spec, root, b.base_from) / "base"), "args": []}
    if job.kind == "base":
        return {"kind": "base", "key": job.key,
                "args": [f"recipe={b.recipe}", *b.overrides, *base_data(spec, root, b.name), f"seed={b.seed}",
                         f"run_dir={root / b.run_dir}", "resume=true"]}
    if job.kind == "finetune" and not job.stage:  # a base's own REMAC finetune, RUN/remac
        run = root / b.run_dir
        return {"kind": "finetune", "key": job.key, "run": str(run), "base": str(run / "base"),
                "args": [f"recipe={b.recipe}", *b.overrides, *base_data(spec, root, b.name), f"seed={b.seed}",
                         f"run_dir={run}", "resume=true", *b.finetune]}
    st = spec.stages[job.stage]
    if job.ev is not None:
        ev = job.ev
        return {"kind": "eval", "key": job.key,
                "args": [f"ckpt={root / b.run_dir}", f"methods={ev.method}", f"delays={ev.delay}",
                         f"horizons={','.join(map(str, ev.horizons))}", f"eval.episodes={st.episodes}",
                         f"eval.seed={st.eval_seed}", f"eval.num_envs={spec.num_envs}", "eval.stop_on_success=true",
                         f"out={eval_dir(spec, root, job.stage, ev)}", *ev.overrides]}
    setup = spec.setups[st.setup]
    if job.kind == "finetune":
        run = finetune_run(spec, root, st.setup, job.finetune, job.seed)
        return {"kind": "finetune", "key": job.key, "run": str(run), "base": str(base_run(spec, root, job.base) / "base"),
                "args": [f"recipe={setup.recipe}", *setup.overrides, *base_data(spec, root, job.base),
                         f"seed={job.seed}", f"run_dir={run}", "resume=true", *spec.finetunes[job.finetune]]}
    row = job.row
    run = row_run(spec, root, st, row, job.seed)
    hs = todo if todo is not None else horizons(spec, st, job.d, row, job.seed)
    out = run / f"eval_{spec.name}" / job.key
    return {"kind": "eval", "key": job.key,
            "args": [f"ckpt={run}", f"methods={row.harness}", f"delays={job.d}", f"horizons={','.join(map(str, hs))}",
                     f"eval.episodes={st.episodes}", f"eval.seed={st.eval_seed}", f"eval.num_envs={spec.num_envs}",
                     "eval.stop_on_success=true", f"out={out}", *row.sampling]}
