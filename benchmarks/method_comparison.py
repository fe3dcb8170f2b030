"""Every method on one harness, on the delay-sensitive variant (issue 13): ``method_comparison.json``.

    python benchmarks/method_comparison.py --list              # stages, jobs and what is done
    python benchmarks/method_comparison.py select              # validation seeds: which REMAC recipe is "best"
    python benchmarks/method_comparison.py flow_dyn            # test seeds: the table (resumes)
    python benchmarks/method_comparison.py diffusion_dyn       # the same rows on the diffusion base
    python benchmarks/method_comparison.py flow_dyn --worker 0/2 & python benchmarks/method_comparison.py flow_dyn --worker 1/2
    python benchmarks/method_comparison.py --report            # only rebuild the results file

A stage is a list of *rows* (a method, the finetune it runs on, eval overrides) over
training seeds and delays; every valid h of each d is evaluated (P = 8: h from max(1, d) to
P - d). Each (row, seed, d) is one job, and each finetune it needs is a job before it:

* bases: the delay-sensitive study's full-length flow or diffusion bases (a stage's ``Setup``;
  ``benchmarks/delay_sensitive.py`` RUNS ``flow_moving_ref_full``, ``diffusion_moving_ref_full``
  and their seeds), pretrained first if missing (pretrain them before starting two workers:
  a base has no claim);
* finetunes: ``runs/mc/<setup>/<finetune>_s<seed>/`` (base linked in), made by
  ``run_finetune`` (the code of ``remac-ft fit``) with ``resume=true``;
* evaluations: ``<run>/eval_mc/<stage>_<method>_d<d>/results.json`` (``run_eval``, the code
  of ``remac-ft eval``). A cell already measured with the same settings anywhere under the
  run (e.g. by ``delay_sensitive.py``, ``<run>/eval_ds``) counts as done and is reused.

Several workers share a stage (each then runs torch on one thread, unless ``OMP_NUM_THREADS``
says otherwise: two threads a worker oversubscribe the cores): each claims a job by creating ``<job>.claim`` (holding its
pid) and skips jobs claimed by a live process, so ``--worker 0/2`` and ``1/2`` never train
the same finetune twice; a worker's own share starts at its index so both begin at once.

Rows of ``benchmarks/results/method_comparison.json`` (merged by key with the rows other
studies wrote, ``benchmarks/comparison.py``): one per (method, d, h) and one per (method, d)
with ``h = "mean"``, each pooling the training seeds (``per_seed`` keeps the spread).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from remac_ft.studies.rows import merge_rows, pooled_row  # noqa: E402
from delay_sensitive import RUNS as DS_RUNS, Run, parse_share  # noqa: E402

from remac_ft.seeds import TEST_EVAL_SEED, VALIDATION_EVAL_SEED  # noqa: E402

EPISODES = 100
NOISE = 0.02  # the variant's execution noise (rad), as in its demonstrations
COMMON = ("data.strategies=ref", "data.dir=data/ds_moving_ref")  # the calibrated variant (issue 12)
VARIANT = "moving_ref"  # moving cube, the `ref` strategy only, noise 0.02 (docs/results/delay_sensitive.md)

# the bases: the delay-sensitive study's, and the shipped flow transfer cube's (the recipe as
# `remac-ft pretrain` runs it; the no-regression check of the preset on the original task)
BASES: dict[str, Run] = {
    **DS_RUNS,
    "flow_transfer_cube": Run("flow_transfer_cube", "runs/flow_transfer_cube", 0,
                              "remac-ft pretrain recipe=flow_transfer_cube seed=0 run_dir=runs/flow_transfer_cube"),
}


@dataclass(frozen=True)
class Setup:
    """One policy on one task variant: its recipe, its bases (training seed -> ``BASES`` key),
    the folder of its finetunes, ``runs/mc/<runs>/``, and what its rows are keyed by."""
    policy: str
    recipe: str
    bases: tuple[tuple[int, str], ...]
    runs: str
    data: tuple[str, ...] = COMMON  # data overrides of every finetune
    noise: float = NOISE  # the execution noise its evaluations run with (the recipe's)
    task: str = "transfer_cube_moving"
    variant: str = VARIANT
    chunk: int = 8

    def base_key(self, seed: int) -> str:
        return dict(self.bases)[seed]


FLOW = Setup("flow", "flow_transfer_cube_dyn",
             ((0, "flow_moving_ref_full"), (1, "flow_moving_ref_full_s1"), (2, "flow_moving_ref_full_s2")), VARIANT)
DIFFUSION = Setup("diffusion", "diffusion_transfer_cube_dyn",
                  ((0, "diffusion_moving_ref_full"), (1, "diffusion_moving_ref_full_s1"),
                   (2, "diffusion_moving_ref_full_s2")), f"{VARIANT}_diffusion")
# the shipped task (static cube, joint velocities observed, no execution noise, P = 16)
FLOW_TC = Setup("flow", "flow_transfer_cube", ((0, "flow_transfer_cube"),), "flow_transfer_cube", data=(),
                noise=0.0, task="transfer_cube", variant="standard", chunk=16)

# finetunes: remac.* overrides on the recipe (the same data and seed as its base)
OFF = ("remac.prefix_mask=false", "remac.curriculum=false", "remac.delta_loss=false")
FINETUNES: dict[str, tuple[str, ...]] = {
    # (remac.preset=paper pinned: the _dyn recipes default to best, chosen by this comparison)
    "lora": (*OFF, "remac.preset=paper"),  # the paper's "+LoRA": the finetune with every REMAC component off
    "ttrtc": ("remac.method=ttrtc", "remac.preset=paper"),  # training-time RTC (SPEC section 9)
    "paper": ("remac.preset=paper",),  # the paper's REMAC (the recipe's `remac-ft fit` before this comparison)
    # the provisional preset (before `select`): anneal_delays=false, self_cond_rows=prefix,
    # prefix_time=clean, init noise
    "best": ("remac.preset=best", "remac.anneal_delays=false"),
    # candidates: one key of the provisional preset put back each (`select`, validation seeds)
    "best_chunk_time": ("remac.preset=best", "remac.anneal_delays=false", "remac.prefix_time=chunk"),
    # the chosen one, today's remac.preset=best (annealing explicit: it is what `select` chose)
    "best_anneal": ("remac.preset=best", "remac.anneal_delays=true"),
    # diffusion's candidates (`diffusion_select`): today's preset with its curriculum off. (The
    # Delta term is not a candidate: L_delta equals L_m in value and gradient, so with AdamW it
    # only rescales the loss; remac_ft/remac/losses.py)
    "best_anneal_nocurr": ("remac.preset=best", "remac.anneal_delays=true", "remac.curriculum=false"),
}


@dataclass(frozen=True)
class Row:
    method: str  # the row's name in method_comparison.json
    harness: str  # the eval method (remac_ft.execution.strategies)
    finetune: str = ""  # a key of FINETUNES; "" = the base
    overrides: tuple[str, ...] = ()  # eval overrides (sampling.init=...)
    delays: tuple[int, ...] = (1, 2, 3, 4)
    #: training seeds on which only the h = d cells are run (where naive fails; the whole row
    #: at d = 4, the largest delay, whose only valid h is 4): the CPU budget's cut
    hd_seeds: tuple[int, ...] = ()
    #: delays at which every seed runs the h = d cell only (d = 1, where naive does not fail)
    hd_delays: tuple[int, ...] = ()
    #: the training seeds the row runs on at all (() = the stage's)
    seeds: tuple[int, ...] = ()
    #: of its ``hd_seeds``, those that still run every h at d = 0 (which has no h = d cell)
    d0_seeds: tuple[int, ...] = ()


ALL_D = (0, 1, 2, 3, 4)
# every finetuned row names its sampling start, so rows sharing a finetune never share cells
NOISE_INIT, PREFIX_INIT = ("sampling.init=noise",), ("sampling.init=prefix",)


@dataclass
class Stage:
    note: str
    rows: list[Row]
    seeds: tuple[int, ...]
    eval_seed: int
    cells: tuple[tuple[int, int], ...] = ()  # (d, h) subset; () = every valid h of the row's delays
    episodes: int = EPISODES
    to_comparison: bool = True
    setup: Setup = FLOW


HD12 = (1, 2)  # the second and third training seeds of the rows that are cut to h = d
PEERS = [Row("sync", "sync", delays=(0,)), Row("naive", "naive"), Row("te", "te", hd_seeds=HD12),
         Row("rtc", "rtc", hd_seeds=HD12), Row("bid", "bid", hd_seeds=HD12), Row("lora", "remac", "lora", NOISE_INIT, ALL_D, hd_seeds=HD12, hd_delays=(1,)),
         Row("ttrtc", "ttrtc", "ttrtc", (), ALL_D), Row("remac", "remac", "paper", PREFIX_INIT, ALL_D, hd_seeds=HD12, hd_delays=(1,))]
# remac_best: today's preset (`select`'s choice); the provisional preset's rows were measured
# before the choice and stay as their own rows (cut to h = d on the later seeds' d = 1-3)
BEST = [Row("remac_best", "remac", "best_anneal", NOISE_INIT, ALL_D),
        Row("remac_best+rtc", "remac+rtc", "best_anneal", NOISE_INIT, ALL_D, hd_seeds=(0, 1, 2)),
        Row("remac_provisional", "remac", "best", NOISE_INIT, ALL_D, hd_seeds=HD12, hd_delays=(1,)),
        Row("remac_provisional+rtc", "remac+rtc", "best", NOISE_INIT, ALL_D, hd_seeds=(0, 1, 2))]
# diffusion: the same methods, cut harder to fit the CPU (a diffusion BID cell costs ~8 min
# here, a finetune ~8 min): every valid h on seed 0 for each row and on seed 1 for the base and
# remac_flow_best; elsewhere h = d only (where naive fails); finetunes on seeds 0-1
# (remac_flow_best, ttrtc) or seed 0 (paper); BID on seed 0 at h = d.
# remac_best is diffusion's own preset (`diffusion_select`: every REMAC training term off, so
# its finetune is lora's, presets.POLICY_PRESETS); seeds 1 and 2 at d = 0 and h = d.
# remac_flow_best is the preset chosen on flow (the `best` of the first diffusion run).
_S01, _S0 = (0, 1), (0,)
DIFFUSION_ROWS = [Row("remac_best", "remac", "lora", NOISE_INIT, ALL_D, hd_seeds=(1, 2), d0_seeds=(1, 2)),
                  Row("remac_flow_best", "remac", "best_anneal", NOISE_INIT, ALL_D, seeds=_S01),
                  Row("remac_flow_best+rtc", "remac+rtc", "best_anneal", NOISE_INIT, ALL_D, hd_seeds=_S01, seeds=_S01),
                  Row("sync", "sync", delays=(0,)), Row("naive", "naive", hd_seeds=(2,)),
                  Row("te", "te", hd_seeds=(0, 1, 2)), Row("rtc", "rtc", hd_seeds=(0, 1, 2)),
                  Row("bid", "bid", hd_seeds=_S0, seeds=_S0),
                  Row("lora", "remac", "lora", NOISE_INIT, ALL_D, seeds=_S0),
                  Row("ttrtc", "ttrtc", "ttrtc", (), ALL_D, hd_seeds=(1,), seeds=_S01),
                  Row("remac", "remac", "paper", PREFIX_INIT, ALL_D, seeds=_S0)]
# validation: the cells that tell (d = 0 at short and long h; h = d, where naive fails; h > d)
SELECT_CELLS = ((0, 2), (0, 4), (0, 8), (1, 1), (2, 2), (2, 4), (3, 3), (4, 4))
# diffusion's validation asks where remac_best loses d = 0 (test seeds: 0.76 against sync 0.84):
# four d = 0 cells, and h = d at d = 2 and 4 (where naive fails) to keep what the preset wins
DIFFUSION_SELECT_CELLS = ((0, 1), (0, 2), (0, 4), (0, 8), (2, 2), (4, 4))

STAGES = {
    "select": Stage("which REMAC recipe is `best`: candidates on the seed-0 base, validation seeds",
                    [Row("remac", "remac", "paper", PREFIX_INIT, ALL_D),
                     Row("provisional", "remac", "best", NOISE_INIT, ALL_D),
                     Row("provisional+init_prefix", "remac", "best", PREFIX_INIT, ALL_D),
                     Row("provisional+chunk_time", "remac", "best_chunk_time", NOISE_INIT, ALL_D),
                     Row("provisional+anneal", "remac", "best_anneal", NOISE_INIT, ALL_D),
                     Row("lora", "remac", "lora", NOISE_INIT, ALL_D), Row("ttrtc", "ttrtc", "ttrtc", (), ALL_D),
                     Row("naive", "naive", delays=(1, 2, 3, 4)), Row("sync", "sync", delays=(0,))],
                    seeds=(0,), eval_seed=VALIDATION_EVAL_SEED, cells=SELECT_CELLS, to_comparison=False),
    # which REMAC component costs diffusion its d = 0 (one finetune a key, seed-0 base, validation seeds):
    # the annealed delay interval (the provisional preset turns it off), the curriculum, or both
    # with the mask (lora: every component off)
    "diffusion_select": Stage("which REMAC recipe is `best` on diffusion: candidates on the seed-0 diffusion "
                              "base, validation seeds",
                              [Row("flow_best", "remac", "best_anneal", NOISE_INIT, ALL_D),
                               Row("provisional", "remac", "best", NOISE_INIT, ALL_D),
                               Row("flow_best-curriculum", "remac", "best_anneal_nocurr", NOISE_INIT, ALL_D),
                               Row("lora", "remac", "lora", NOISE_INIT, ALL_D),
                               Row("naive", "naive", delays=(2, 4)), Row("sync", "sync", delays=(0,))],
                              seeds=(0,), eval_seed=VALIDATION_EVAL_SEED, cells=DIFFUSION_SELECT_CELLS,
                              to_comparison=False, setup=DIFFUSION),
    "flow_dyn": Stage("every method on the calibrated flow variant, training seeds 0-2, test seeds",
                      BEST + PEERS, seeds=(0, 1, 2), eval_seed=TEST_EVAL_SEED),
    # the same rows with the diffusion base; remac_best is diffusion's own preset (`diffusion_select`)
    "diffusion_dyn": Stage("every method on the calibrated variant with the diffusion base, training seeds 0-2, "
                           "test seeds", DIFFUSION_ROWS, seeds=(0, 1, 2), eval_seed=TEST_EVAL_SEED, setup=DIFFUSION),
    # no regression on the shipped task: the preset against the base on the transfer cube cells
    # the earlier benchmark measured (h = 4, 8, 12; docs/results/transfer_cube.md)
    "flow_tc": Stage("REMAC (best) on the shipped flow transfer cube (static cube, joint velocities, no noise), "
                     "training seed 0, test seeds",
                     [Row("remac_best", "remac", "best_anneal", NOISE_INIT, ALL_D), Row("sync", "sync", delays=(0,)),
                      Row("naive", "naive")],
                     seeds=(0,), eval_seed=TEST_EVAL_SEED, setup=FLOW_TC,
                     cells=tuple((d, h) for d in ALL_D for h in (4, 8, 12))),
}


# ----------------------------------------------------------------------------- where things are

def base_run(setup: Setup, seed: int) -> Path:
    return ROOT / BASES[setup.base_key(seed)].run_dir


def finetune_run(setup: Setup, name: str, seed: int) -> Path:
    return ROOT / "runs" / "mc" / setup.runs / f"{name}_s{seed}"


def row_run(setup: Setup, row: Row, seed: int) -> Path:
    return finetune_run(setup, row.finetune, seed) if row.finetune else base_run(setup, seed)


def horizons(stage: Stage, d: int, row: Row | None = None, seed: int | None = None) -> list[int]:
    """The h evaluated at d: every valid h (h <= P - d, P the setup's chunk), or the stage's
    subset, or h = d only for a row's ``hd_seeds`` (except d = 0 for its ``d0_seeds``)."""
    hs = list(range(max(1, d), stage.setup.chunk - d + 1))
    if row is not None and row.seeds and seed not in row.seeds:
        return []
    if row is not None and (seed in row.hd_seeds or d in row.hd_delays) and not (d == 0 and seed in row.d0_seeds):
        hs = [h for h in hs if h == d]
    return [h for h in hs if not stage.cells or (d, h) in stage.cells]


_CACHE: dict[Path, tuple[float, dict]] = {}


def _results(run: Path) -> list[dict]:
    out = []
    for f in sorted(run.glob("eval_*/*/results.json")):
        m = f.stat().st_mtime
        if f not in _CACHE or _CACHE[f][0] != m:
            _CACHE[f] = (m, json.loads(f.read_text()))
        out.append(_CACHE[f][1])
    return out


def _init(row: Row) -> str | None:
    for o in row.overrides:
        if o.startswith("sampling.init="):
            return o.split("=", 1)[1]
    return None


def results_path(stage_name: str) -> Path:
    """The committed results file a stage's rows go to."""
    if STAGES[stage_name].to_comparison:
        return ROOT / "benchmarks" / "results" / "method_comparison.json"
    return ROOT / "benchmarks" / "results" / f"method_comparison_{stage_name}.json"


_RECORDED: dict[str, tuple[float, dict]] = {}  # stage -> (file mtime, cells)


def recorded_cells(stage_name: str) -> dict[tuple[str, int, int, int], dict]:
    """(method, training seed, d, h) -> cell, rebuilt from the stage's rows in its committed
    results file (``per_seed`` holds each seed's success over ``stage.episodes`` episodes).

    A machine here starts with an empty ``runs/``: these cells let a later session skip what
    an earlier one measured (and the finetunes only those cells needed) instead of dropping
    the rows it cannot remeasure."""
    st, path = STAGES[stage_name], results_path(stage_name)
    if not path.exists():
        return {}
    mtime = path.stat().st_mtime
    if _RECORDED.get(stage_name, (None,))[0] != mtime:
        out = {}
        for r in json.loads(path.read_text()).get("rows", []):
            if (r.get("stage") != stage_name or r["h"] == "mean" or r.get("eval_seed") != st.eval_seed
                    or r.get("variant") != st.setup.variant or r.get("policy") != st.setup.policy
                    or int(r["episodes"]) != st.episodes * len(r["seeds"])):
                continue
            for s, rate in r["per_seed"].items():
                k = round(float(rate) * st.episodes)
                out[(r["method"], int(s), int(r["d"]), int(r["h"]))] = {
                    "method": r.get("harness"), "delay": int(r["d"]), "horizon": int(r["h"]),
                    "episodes": st.episodes, "successes": k, "success_rate": k / st.episodes, "recorded": True}
        _RECORDED[stage_name] = (mtime, out)
    return _RECORDED[stage_name][1]


def find_cell(stage: Stage, row: Row, seed: int, d: int, h: int) -> dict | None:
    """The measured (row, seed, d, h) cell with this stage's settings, wherever under the run it
    is, else the one the committed results file recorded."""
    cell = _find_on_disk(stage, row, seed, d, h)
    if cell is None:
        name = next(k for k, v in STAGES.items() if v is stage)
        cell = recorded_cells(name).get((row.method, seed, d, h))
    return cell


def _find_on_disk(stage: Stage, row: Row, seed: int, d: int, h: int) -> dict | None:
    for res in _results(row_run(stage.setup, row, seed)):
        c = res["config"]
        if (c["episodes"] != stage.episodes or c["seed"] != stage.eval_seed
                or abs(float(c["action_noise_std"]) - stage.setup.noise) > 1e-9 or not c.get("stop_on_success")):
            continue
        if _init(row) is not None and c.get("init") != _init(row):
            continue
        for cell in res["cells"]:
            if cell["method"] == row.harness and cell["delay"] == d and cell["horizon"] == h:
                return cell
    return None


# ----------------------------------------------------------------------------- jobs

@dataclass(frozen=True)
class Job:
    kind: str  # "base" | "finetune" | "eval"
    seed: int
    finetune: str = ""
    row: Row | None = None
    d: int = 0

    @property
    def name(self) -> str:
        if self.kind == "base":
            return f"base_s{self.seed}"
        if self.kind == "finetune":
            return f"{self.finetune}_s{self.seed}"
        return f"{self.row.method.replace('+', '_')}_s{self.seed}_d{self.d}"


def jobs(stage_name: str) -> list[Job]:
    """Evaluation jobs in priority order (largest delay and d = 0 first), their finetunes before them."""
    st = STAGES[stage_name]
    out: list[Job] = []
    order = [4, 0, 2, 3, 1]
    for d in order:
        for seed in st.seeds:
            for row in st.rows:
                if d not in row.delays or not horizons(st, d, row, seed):
                    continue
                if row.finetune:
                    ft = Job("finetune", seed, row.finetune)
                    if ft not in out:
                        out.append(ft)
                out.append(Job("eval", seed, row=row, d=d))
    return out


def is_done(stage_name: str, job: Job) -> bool:
    from remac_ft.checkpoint import CONFIG_FILE
    from remac_ft.remac.export import finetune_dir

    if job.kind == "finetune":
        method = "ttrtc" if "remac.method=ttrtc" in FINETUNES[job.finetune] else "remac"
        return (finetune_run(STAGES[stage_name].setup, job.finetune, job.seed) / finetune_dir(method)
                / CONFIG_FILE).exists()
    st = STAGES[stage_name]
    return all(find_cell(st, job.row, job.seed, job.d, h) is not None for h in horizons(st, job.d, job.row, job.seed))


def _ready(stage_name: str, job: Job) -> bool:
    return job.kind != "eval" or not job.row.finetune or is_done(stage_name, Job("finetune", job.seed, job.row.finetune))


def _claim(stage_name: str, job: Job) -> Path | None:
    claims = ROOT / "runs" / "mc" / "claims"
    claims.mkdir(parents=True, exist_ok=True)
    # a finetune is shared by the stages of one setup, an evaluation belongs to its stage
    f = claims / (f"{stage_name}_{job.name}.claim" if job.kind == "eval"
                  else f"{STAGES[stage_name].setup.runs}_{job.name}.claim")
    if f.exists():
        try:
            os.kill(int(f.read_text() or 0), 0)
            return None  # a live worker has it
        except (ProcessLookupError, ValueError):
            f.unlink(missing_ok=True)  # its worker died: take it over
    try:
        fd = os.open(f, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return None
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    return f


def run_job(stage_name: str, job: Job) -> None:
    from remac_ft.config.loader import load_config
    from remac_ft.execution.evaluate import run_eval

    setup = STAGES[stage_name].setup
    if job.kind == "finetune":
        from remac_ft.remac.fit import run_finetune

        run = finetune_run(setup, job.finetune, job.seed)
        run.mkdir(parents=True, exist_ok=True)
        base = _ensure_base(setup, job.seed)
        if not (run / "base").exists():
            (run / "base").symlink_to(os.path.relpath(base, run))  # relative: runs/ may move
        args = [f"recipe={setup.recipe}", *setup.data, f"seed={job.seed}", f"run_dir={run}", "resume=true", *FINETUNES[job.finetune]]
        print(f"[finetune] {' '.join(args)}", flush=True)
        run_finetune(load_config(args, command="fit"), base)
        return
    st, row = STAGES[stage_name], job.row
    run = row_run(setup, row, job.seed)
    if not row.finetune:
        _ensure_base(setup, job.seed)
    todo = [h for h in horizons(st, job.d, row, job.seed) if find_cell(st, row, job.seed, job.d, h) is None]
    out = run / "eval_mc" / f"{stage_name}_{job.name}"
    args = [f"ckpt={run}", f"methods={row.harness}", f"delays={job.d}", f"horizons={','.join(map(str, todo))}",
            f"eval.episodes={st.episodes}", f"eval.seed={st.eval_seed}", "eval.num_envs=15",
            "eval.stop_on_success=true", f"out={out}", *row.overrides]
    print(f"[eval] {stage_name} {job.name} h={todo}", flush=True)
    run_eval(load_config(args, command="eval"))


def _ensure_base(setup: Setup, seed: int) -> Path:
    import shlex
    import subprocess

    r = BASES[setup.base_key(seed)]
    base = ROOT / r.run_dir / "base"
    if not (base / "recipe.yaml").exists():
        cmd = [*shlex.split(r.pretrain), "resume=true"]
        print(f"[pretrain] {' '.join(cmd)}", flush=True)
        subprocess.run(cmd, cwd=ROOT, check=True)
    return base


def work(stage_name: str, worker: tuple[int, int], seeds: tuple[int, ...] | None = None,
         rows: tuple[str, ...] | None = None) -> None:
    """Run this stage's jobs (of the given training seeds and rows, default all) until none is
    left; several workers share them by claims."""
    k, n = worker
    js = [j for j in jobs(stage_name) if (seeds is None or j.seed in seeds)
          and (rows is None or j.kind != "eval" or j.row.method in rows)]
    js = js[k:] + js[:k] if n > 1 else js  # start at a different job than the other workers
    while True:
        evals = [j for j in js if j.kind == "eval" and not is_done(stage_name, j)]
        needed = {(j.seed, j.row.finetune) for j in evals if j.row.finetune}  # a finetune only for cells still to do
        todo = [j for j in js if (j in evals) or (j.kind == "finetune" and (j.seed, j.finetune) in needed
                                                  and not is_done(stage_name, j))]
        if not todo:
            return
        progressed = False
        for j in todo:
            if not _ready(stage_name, j) or is_done(stage_name, j):
                continue
            claim = _claim(stage_name, j)
            if claim is None:
                continue
            try:
                run_job(stage_name, j)
            finally:
                claim.unlink(missing_ok=True)
            progressed = True
            break  # re-scan from the top: priorities first
        if not progressed:
            time.sleep(15)  # everything left is claimed by another worker or waits for its finetune


# ----------------------------------------------------------------------------- report

def collect(stage_name: str) -> list[dict]:
    """Rows pooled over the stage's training seeds: every (method, d, h) and (method, d, "mean")."""
    st = STAGES[stage_name]
    rows = []
    for row in st.rows:
        for d in row.delays:
            per_h = {}
            for h in horizons(st, d):
                cells = [(s, c) for s in st.seeds if (c := find_cell(st, row, s, d, h)) is not None]
                if cells:
                    per_h[h] = cells
            key = {"task": st.setup.task, "variant": st.setup.variant, "policy": st.setup.policy, "method": row.method,
                   "d": d}
            extra = {"eval_seed": st.eval_seed, "harness": row.harness, "finetune": row.finetune or "base",
                     "eval_overrides": list(row.overrides), "stage": stage_name}
            for h, cells in per_h.items():
                rows.append({**pooled_row(cells, **key, h=h), **extra})
            valid = horizons(st, d)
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


def markdown(rows: list[dict]) -> str:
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
    lines.append("(per cell, pooled over the training seeds measured (how many); 100 episodes a seed)")
    return "\n".join(lines)


def targets(rows: list[dict]) -> list[str]:
    """Issue 13's targets for remac_best on this variant (means over valid h; naive's d = 0 is sync)."""
    mean = {(r["method"], r["d"]): r["success"] for r in rows if r["h"] == "mean"}
    if ("sync", 0) in mean:
        mean[("naive", 0)] = mean[("sync", 0)]
    best, out = "remac_best", []
    if (best, 4) not in mean or ("naive", 4) not in mean:
        return ["targets: remac_best or naive at d = 4 not measured yet"]
    b4 = mean[(best, 4)]
    for peer, margin in (("naive", 0.20), ("rtc", 0.0), ("ttrtc", 0.0), ("te", 0.0)):
        if (peer, 4) in mean:
            need = mean[(peer, 4)] + margin
            out.append(f"d=4: remac_best {b4:.3f} >= {peer} {mean[(peer, 4)]:.3f}{f' + {margin:.2f}' if margin else ''}: "
                       f"{'met' if b4 >= need - 1e-9 else f'missed by {need - b4:.3f}'}")
    for d in range(5):
        if (best, d) in mean and ("naive", d) in mean:
            gap = mean[(best, d)] - (mean[("naive", d)] - 0.02)
            out.append(f"d={d}: remac_best {mean[(best, d)]:.3f} >= naive {mean[('naive', d)]:.3f} - 0.02: "
                       f"{'met' if gap >= -1e-9 else f'missed by {-gap:.3f}'}")
    if (best, 0) in mean:
        drop, ndrop = mean[(best, 0)] - b4, mean[("naive", 0)] - mean[("naive", 4)]
        out.append(f"drop d=0 -> 4: remac_best {drop:.3f} <= half of naive's {ndrop:.3f}: "
                   f"{'met' if drop <= ndrop / 2 + 1e-9 else 'missed'}; moonshot <= 0.05: {'met' if drop <= 0.05 else 'missed'}")
    return out


def report(stage_name: str) -> list[dict]:
    rows = collect(stage_name)
    if not rows:  # nothing measured here (a fresh checkout): keep the committed results as they are
        return rows
    if STAGES[stage_name].to_comparison:
        merge_rows(rows, f"python benchmarks/method_comparison.py {stage_name}", path=results_path(stage_name),
                   owned={"variant": STAGES[stage_name].setup.variant, "stage": stage_name})
    else:
        out = results_path(stage_name)
        from remac_ft.execution.report import write_json

        write_json(out, {"command": f"python benchmarks/method_comparison.py {stage_name}",
                         "note": STAGES[stage_name].note, "rows": rows})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("stages", nargs="*", help=f"stages to run: {', '.join(STAGES)}")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--report", action="store_true", help="only rebuild the results of the given stages (default all)")
    ap.add_argument("--worker", default="0/1", help="K/N: this is worker K of N sharing the stage")
    ap.add_argument("--seeds", help="only the jobs of these training seeds (comma-separated), e.g. while "
                                    "another process still pretrains the other bases")
    ap.add_argument("--rows", help="only the evaluations of these rows (comma-separated methods as the results "
                                   "name them, e.g. remac_best,naive,sync): what to measure first")
    a = ap.parse_args(argv)
    rows = tuple(a.rows.split(",")) if a.rows else None
    unknown = sorted(set(rows or ()) - {r.method for st in STAGES.values() for r in st.rows})
    if unknown:
        print(f"unknown row(s) {unknown} for --rows; rows: "
              f"{', '.join(sorted({r.method for st in STAGES.values() for r in st.rows}))}", file=sys.stderr)
        return 2
    seeds = None
    if a.seeds:
        try:
            seeds = tuple(int(x) for x in a.seeds.split(","))
        except ValueError:
            print(f"--seeds takes comma-separated training seeds, e.g. --seeds 0,1; got {a.seeds!r}", file=sys.stderr)
            return 2
    share = parse_share(a.worker, "--worker")
    if share is None:
        return 2
    k, n = share
    if n > 1 and "OMP_NUM_THREADS" not in os.environ:
        # workers share the cores: torch's default intra-op threads then oversubscribe them, and a
        # diffusion finetune ran 3-5x slower (80 vs 240-390 steps/min, two workers beside a pretrain)
        import torch

        torch.set_num_threads(1)
    bad = [s for s in a.stages if s not in STAGES]
    if bad:
        print(f"unknown stage(s) {bad}; stages: {', '.join(STAGES)}", file=sys.stderr)
        return 2
    if a.list:
        for name in a.stages or STAGES:
            js = jobs(name)
            done = sum(is_done(name, j) for j in js)
            print(f"{name}: {STAGES[name].note}; {done}/{len(js)} jobs done")
        return 0
    if not a.report:
        for s in a.stages:
            work(s, (k, n), seeds, rows)
            report(s)
    for s in a.stages or list(STAGES):
        rows = report(s)
        print(f"## {s}\n{markdown(rows)}")
        if STAGES[s].to_comparison:
            print("\n".join(targets(rows)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
