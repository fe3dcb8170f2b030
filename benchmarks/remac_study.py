"""The REMAC study of the benchmark: naive vs +LoRA vs REMAC, the ablations, per task and policy.

    python benchmarks/remac_study.py --list                      # the studies and their cells
    python benchmarks/remac_study.py act_tc_curve act_insertion  # run (or resume) studies
    python benchmarks/remac_study.py --report                    # only rebuild JSON/markdown/plots
    python benchmarks/remac_study.py act_tc_prefix_h4 --seed 0   # only the rows of training seed 0

A study is a set of *rows* (a trained variant evaluated with one method) over a grid of
delays at one execution horizon. Everything it needs is made on the way, and every finished
piece is skipped on the next call, so a long study can be stopped and resumed:

1. the base policy, ``runs/<recipe>/base`` (``remac-ft pretrain recipe=<recipe>``; the
   dataset is generated first if missing);
2. one finetuned variant per (recipe, variant, training seed):
   ``runs/bench/<recipe>/<variant>_s<seed>/remac`` (``run_finetune``, the code behind
   ``remac-ft fit``), with ``base`` a link to the shared base;
3. one evaluation per (variant, eval settings): ``.../eval_<tag>/results.json``
   (``run_eval``, the code behind ``remac-ft eval``), on the evaluation seeds
   ``remac_ft.seeds.eval_seeds(0, episodes)``, which never overlap the data seeds.

The collected figures go to ``benchmarks/results/study_<name>.json``, ``.md`` and ``.png``.
Variants are the paper's rows: ``lora`` (every REMAC switch off: the "+LoRA" baseline),
``mask`` (+ prefix masking), ``curric`` (+ self-conditioned curriculum), ``remac`` (+ L_delta,
the full method) and single-knob changes of the full method. Nothing here is a test.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"

# finetune variants: remac.* overrides on top of the recipe (the recipe's REMAC is "remac")
OFF = ["remac.prefix_mask=false", "remac.curriculum=false", "remac.delta_loss=false"]
VARIANTS: dict[str, list[str]] = {
    "lora": OFF,
    "mask": ["remac.prefix_mask=true", "remac.curriculum=false", "remac.delta_loss=false"],
    "curric": ["remac.prefix_mask=true", "remac.curriculum=true", "remac.delta_loss=false"],
    "remac": [],
    "sigma1": ["remac.sigma_schedule=constant", "remac.sigma_value=1.0"],
    "sigma0": ["remac.sigma_schedule=constant", "remac.sigma_value=0.0"],
    "qmax4": ["remac.q_max=4"],
    "qmax2": ["remac.q_max=2"],
    "qmin_eq_qmax": ["remac.q_min=QMAX"],  # no annealing: d = q_max for every sample
    "noisy_prefix": ["remac.prefix_input=noisy"],
    "remac_fix": [],  # ACT: the recipe's REMAC retrained after the A~-cache fix (act_tc_cache_fix)
    "sc_prefix": ["remac.self_cond_rows=prefix"],  # A~ only in the prefix input (not the paper's)
    "no_anneal": ["remac.anneal_delays=false"],  # d ~ U{q_min..q_max} throughout (not the paper's)
    "long": ["remac.train.max_steps=6000"],  # twice the recipe's finetune
    "lora_long": [*OFF, "remac.train.max_steps=6000"],
    "prefix": ["remac.prefix_conditioning=true"],  # ACT: the decoder's prefix input (act/prefix.py)
}

# base variants: overrides for the pretraining and every finetune of that base (task.* keys
# must reach both); "" is the recipe's own base, runs/<recipe>/base
BASES: dict[str, list[str]] = {
    "": [],
    "short": ["pretrain.max_steps=2000"],  # a quarter of ACT's schedule: a weaker base, as the paper's seems
    "noqvel": ["task.obs=state_noqvel"],  # no joint velocities in the observation (as ACT's qpos)
}


@dataclass
class Row:
    label: str
    variant: str  # which finetune provides the policy ("remac" also provides the base)
    method: str  # an eval method: naive / te / sync / bid / rtc use the base policy
    seed: int = 0  # training seed of the variant
    eval_overrides: tuple[str, ...] = ()  # e.g. sampling.init=noise, eval.delay_model=noisy


@dataclass
class Study:
    recipe: str
    horizon: int
    delays: list[int]
    rows: list[Row]
    episodes: int = 100
    eval_overrides: tuple[str, ...] = ()  # for every row
    note: str = ""
    num_envs: int = 50
    base: str = ""  # a key of BASES
    #: rows that also go to benchmarks/results/method_comparison.json: label -> method name
    #: there (rows of one method and several training seeds are pooled; benchmarks/comparison.py)
    comparison: dict[str, str] = field(default_factory=dict)
    variant: str = "standard"  # the task variant, for method_comparison.json


FLOW_H4_INIT = ("sampling.init=noise",)
TEST_EVAL = ("eval.seed=2",)  # remac_ft.seeds.TEST_EVAL_SEED: episodes nothing was chosen on


def _prefix_rows(seeds=(0, 1)) -> tuple[list[Row], dict[str, str]]:
    """ACT: naive, te, REMAC without and with the decoder's prefix input (issue 18)."""
    rows = [Row("naive", "remac", "naive"), Row("te", "remac", "te")]
    for s in seeds:
        rows += [Row(f"REMAC s{s}", "remac", "remac", seed=s),
                 Row(f"REMAC + prefix input s{s}", "prefix", "remac", seed=s)]
    names = {"naive": "naive", "te": "te",
             **{f"REMAC s{s}": "remac" for s in seeds}, **{f"REMAC + prefix input s{s}": "remac_prefix" for s in seeds}}
    return rows, names  # chosen from flow_tc_h4's two REMAC rows (d = 0 in particular)


def _main_rows(extra: tuple[str, ...] = ()) -> list[Row]:
    return [Row("naive", "remac", "naive"), Row("+LoRA", "lora", "remac+naive"),
            Row("REMAC", "remac", "remac", eval_overrides=extra)]


STUDIES: dict[str, Study] = {
    "act_tc_curve": Study("act_transfer_cube", 12, list(range(9)), _main_rows(),
                          note="ACT, transfer cube, h = 12 (the paper's cell), d = 0..8"),
    "act_tc_seeds": Study("act_transfer_cube", 12, [4, 6, 8], [
        *[Row(f"REMAC s{s}", "remac", "remac", seed=s) for s in (0, 1, 2)],
        *[Row(f"+LoRA s{s}", "lora", "remac+naive", seed=s) for s in (0, 1, 2)],
    ], note="three training seeds of +LoRA and REMAC (the base is one seed)"),
    "act_tc_ablations": Study("act_transfer_cube", 12, [0, 4, 8], [
        Row("naive", "remac", "naive"), Row("LoRA only", "lora", "remac+naive"),
        Row("+ prefix mask", "mask", "remac"), Row("+ curriculum", "curric", "remac"),
        Row("+ L_delta (REMAC)", "remac", "remac"),
        Row("sigma = 1", "sigma1", "remac"), Row("sigma = 0", "sigma0", "remac"),
        Row("q_max = 4", "qmax4", "remac"), Row("q_min = q_max = 8", "qmin_eq_qmax", "remac"),
    ], note="component rows, sigma schedule and delay interval"),
    "act_tc_h4": Study("act_transfer_cube", 4, [0, 1, 2, 3, 4], [
        *_main_rows(), Row("te", "remac", "te"), Row("REMAC q_max = 4", "qmax4", "remac"),
    ], note="h = 4: the regime where delay breaks naive async on this task"),
    "act_tc_noise": Study("act_transfer_cube", 12, [0, 4, 8], _main_rows(),
                          eval_overrides=("eval.action_noise_std=0.1",),
                          note="Gaussian noise (std 0.1) on every executed action (RTC's Kinetix setting)"),
    "act_tc_noise_mild": Study("act_transfer_cube", 12, [0, 4, 8], _main_rows(),
                               eval_overrides=("eval.action_noise_std=0.02",),
                               note="milder Gaussian action noise (std 0.02 rad, a fifth of act_tc_noise)"),
    "act_tc_displace": Study("act_transfer_cube", 12, [0, 4, 8], _main_rows(),
                             eval_overrides=("eval.displace_prob=1.0",),
                             note="every episode: the object moved by up to 5 cm at a random step"),
    "act_tc_short_base": Study("act_transfer_cube", 12, [0, 4, 8], _main_rows(), base="short",
                               note="base quality: a base pretrained 2000 steps instead of 8000"),
    "act_tc_noqvel": Study("act_transfer_cube", 4, [0, 1, 2, 3, 4], [*_main_rows(), Row("te", "remac", "te")],
                           base="noqvel",
                           note="h = 4 without joint velocities in the observation: is naive's collapse a velocity feedback loop?"),
    "act_tc_noqvel_h12": Study("act_transfer_cube", 12, [0, 4, 8], _main_rows(), base="noqvel",
                               note="the paper's cell, base without joint velocities in the observation"),
    "act_tc_no_anneal": Study("act_transfer_cube", 12, [0, 4, 8], [
        Row("naive", "remac", "naive"), Row("REMAC (annealed interval)", "remac", "remac"),
        Row("REMAC, whole interval from the start", "no_anneal", "remac"),
    ], note="the first rows of a chunk are trained least under the annealed delay interval"),
    "act_tc_noqvel_no_anneal": Study("act_transfer_cube", 4, [0, 1, 2, 3, 4], [
        Row("naive", "remac", "naive"), Row("REMAC (annealed interval)", "remac", "remac"),
        Row("REMAC, whole interval from the start", "no_anneal", "remac"),
    ], base="noqvel", note="h = 4, base without joint velocities: the annealed interval at small d"),
    "act_tc_noqvel_noise": Study("act_transfer_cube", 12, [0, 4, 8], _main_rows(), base="noqvel",
                                 eval_overrides=("eval.action_noise_std=0.01",),
                                 note="Gaussian action noise (std 0.01, chosen on eval.seed=1 episodes: the "
                                      "base keeps 0.80 there) on the base without joint velocities"),
    "act_tc_long_finetune": Study("act_transfer_cube", 12, [0, 4, 8], [
        Row("+LoRA, 6000 steps", "lora_long", "remac+naive"), Row("REMAC, 6000 steps", "long", "remac"),
    ], note="training length: the finetune twice as long (3000 -> 6000 LoRA steps)"),
    "act_insertion": Study("act_insertion", 30, [0, 5, 10], _main_rows(),
                           note="ACT, insertion, h = 30, d in {0, 5, 10}"),
    "flow_insertion": Study("flow_insertion", 8, [0, 2, 4], [
        *_main_rows(), Row("REMAC, init noise", "remac", "remac", eval_overrides=("sampling.init=noise",)),
    ], note="flow, insertion, h = 8 (flow's chunk is 16 steps: the paper's h = 30 does not fit)"),
    "diffusion_insertion": Study("diffusion_insertion", 8, [0, 2, 4], _main_rows(),
                                 note="diffusion, insertion, h = 8 (16-step chunk: the paper's h = 30 does not fit)"),
    "flow_tc": Study("flow_transfer_cube", 8, [0, 2, 4], [
        *_main_rows(), Row("REMAC, init noise", "remac", "remac", eval_overrides=("sampling.init=noise",)),
    ], note="flow, transfer cube, h = 8"),
    "flow_tc_methods": Study("flow_transfer_cube", 8, [0, 2, 4], [
        Row("sync", "remac", "sync"), Row("te", "remac", "te"), Row("bid", "remac", "bid"),
        Row("rtc", "remac", "rtc"), Row("remac+rtc", "remac", "remac+rtc"),
    ], note="flow, transfer cube, h = 8: the other execution methods on the same seeds as flow_tc "
            "(remac+bid with init noise is not run: BID costs ~7 s an episode on 2 cores)"),
    "flow_tc_h4_methods": Study("flow_transfer_cube", 4, [0, 2, 4], [
        Row("sync", "remac", "sync"), Row("te", "remac", "te"),
    ], note="flow, h = 4: sync and te (rtc, remac+rtc in flow_tc_h4_rtc; bid at h = 4 costs ~7 s an "
            "episode on 2 cores and has 50-episode cells in the asynchronous-evaluation section)"),
    "flow_tc_h4": Study("flow_transfer_cube", 4, [0, 2, 4], [
        *_main_rows(), Row("REMAC, init noise", "remac", "remac", eval_overrides=("sampling.init=noise",)),
    ], note="flow, transfer cube, h = 4: the regime where delay breaks naive async"),
    "flow_tc_h4_noqvel": Study("flow_transfer_cube", 4, [0, 2, 4], [
        *_main_rows(), Row("REMAC, init noise", "remac", "remac", eval_overrides=("sampling.init=noise",)),
        Row("te", "remac", "te"),
        Row("LoRA only, prefix held, init noise", "lora", "remac", eval_overrides=("sampling.init=noise",)),
    ], base="noqvel", note="flow, h = 4, base without joint velocities: is flow's collapse the velocity feedback too?"),
    "flow_tc_h4_noqvel_seeds": Study("flow_transfer_cube", 4, [0, 2, 4], [
        *[Row(f"REMAC s{s}, init noise", "remac", "remac", seed=s, eval_overrides=("sampling.init=noise",))
          for s in (0, 1, 2)],
        *[Row(f"LoRA only s{s}, prefix held, init noise", "lora", "remac", seed=s,
              eval_overrides=("sampling.init=noise",)) for s in (0, 1, 2)],
    ], base="noqvel", note="three training seeds of the flow h = 4 cells without joint velocities"),
    "flow_tc_h4_ablations": Study("flow_transfer_cube", 4, [0, 2, 4], [
        Row("LoRA only", "lora", "remac", eval_overrides=FLOW_H4_INIT),
        Row("+ prefix mask", "mask", "remac", eval_overrides=FLOW_H4_INIT),
        Row("+ curriculum", "curric", "remac", eval_overrides=FLOW_H4_INIT),
        Row("+ L_delta (REMAC)", "remac", "remac", eval_overrides=FLOW_H4_INIT),
        Row("sigma = 0", "sigma0", "remac", eval_overrides=FLOW_H4_INIT),
        Row("sigma = 1", "sigma1", "remac", eval_overrides=FLOW_H4_INIT),
        Row("prefix_input = noisy", "noisy_prefix", "remac", eval_overrides=FLOW_H4_INIT),
    ], note="flow ablations at h = 4, every row sampled with the prefix held (remac)"),
    "flow_tc_h4_hold_prefix": Study("flow_transfer_cube", 4, [0, 2, 4], [
        Row("LoRA only, prefix held", "lora", "remac"), Row("REMAC", "remac", "remac"),
    ], note="control: is REMAC's gain the sampling (prefix held, A^0 = A_p) or the training?"),
    "flow_tc_h4_rtc": Study("flow_transfer_cube", 4, [0, 2, 4], [
        Row("rtc", "remac", "rtc"), Row("remac+rtc", "remac", "remac+rtc"),
    ], note="flow, h = 4, guided inpainting on the base and on REMAC"),
    "flow_tc_ablations": Study("flow_transfer_cube", 8, [0, 4], [
        Row("REMAC (clean prefix input)", "remac", "remac", eval_overrides=("sampling.init=noise",)),
        Row("REMAC, prefix_input = noisy", "noisy_prefix", "remac", eval_overrides=("sampling.init=noise",)),
        Row("REMAC, sigma = 0", "sigma0", "remac", eval_overrides=("sampling.init=noise",)),
        Row("REMAC, q_max = 2", "qmax2", "remac", eval_overrides=("sampling.init=noise",)),
    ], note="flow ablations (sampling init = noise, see the flow study for prefix vs noise)"),
    "flow_tc_delay_models": Study("flow_transfer_cube", 8, [2, 4], [
        *[Row(f"{m}, {dm}", "remac", m, eval_overrides=(f"eval.delay_model={dm}", "sampling.init=noise"))
          for m in ("rtc", "remac") for dm in ("fixed", "noisy", "spiky", "window_max")],
    ], note="robustness to the delay estimate (the estimate is what prefix holding and RTC use)"),
    "flow_tc_h4_noqvel_delay_models": Study("flow_transfer_cube", 4, [2, 4], [
        *[Row(f"{m}, {dm}", "remac", m, eval_overrides=(f"eval.delay_model={dm}", "sampling.init=noise"))
          for m in ("naive", "rtc", "remac") for dm in ("fixed", "noisy", "spiky", "window_max")],
    ], base="noqvel", note="robustness to the delay estimate where delay hurts the base: flow, h = 4, "
                           "without joint velocities (naive does not use the estimate; window_max also jitters the true delay)"),
    "diffusion_tc_ablations": Study("diffusion_transfer_cube", 8, [0, 4], [
        Row("LoRA only", "lora", "remac"), Row("+ prefix mask", "mask", "remac"),
        Row("+ curriculum", "curric", "remac"), Row("+ L_delta (REMAC)", "remac", "remac"),
        Row("sigma = 1", "sigma1", "remac"),
    ], note="diffusion: which REMAC component costs success at d = 0 (every row sampled with the prefix held)"),
    "act_tc_cache_fix": Study("act_transfer_cube", 12, [0, 4, 8], [
        Row("naive", "remac", "naive"), Row("REMAC, trained before the A~ cache fix", "remac", "remac"),
        Row("REMAC, retrained after it", "remac_fix", "remac"),
    ], note="ACT's REMAC variants were trained before the fix of the self-conditioning cache: does it matter?"),
    "diffusion_tc_self_cond_rows": Study("diffusion_transfer_cube", 8, [0, 2, 4], [
        Row("naive", "remac", "naive"), Row("REMAC (A~ in every row, SPEC eq. 4)", "remac", "remac"),
        Row("REMAC, A~ only in the prefix input", "sc_prefix", "remac"),
    ], note="diffusion: with the eps target, a self-conditioned sample is trained to reproduce A~; "
            "self-conditioning only the prefix rows keeps the ground truth in the trained rows"),
    "diffusion_tc_seeds": Study("diffusion_transfer_cube", 8, [0, 2, 4], [
        *[Row(f"REMAC s{s}", "remac", "remac", seed=s) for s in (0, 1, 2)],
        *[Row(f"+LoRA s{s}", "lora", "remac+naive", seed=s) for s in (0, 1, 2)],
    ], note="three training seeds of diffusion +LoRA and REMAC (the base is one seed)"),
    "flow_tc_h4_self_cond_rows": Study("flow_transfer_cube", 4, [0, 2, 4], [
        Row("LoRA only", "lora", "remac", eval_overrides=FLOW_H4_INIT),
        Row("REMAC (A~ in every row, SPEC eq. 4)", "remac", "remac", eval_overrides=FLOW_H4_INIT),
        Row("REMAC, A~ only in the prefix input", "sc_prefix", "remac", eval_overrides=FLOW_H4_INIT),
    ], note="flow, h = 4, prefix held, init noise: which rows of a self-conditioned sample take A~"),
    "act_tc_prefix_h4": Study("act_transfer_cube", 4, [0, 1, 2, 3, 4], _prefix_rows()[0], eval_overrides=TEST_EVAL,
                              comparison=_prefix_rows()[1],
                              note="ACT, h = 4, test episodes (eval.seed=2): REMAC with the decoder's prefix input"),
    "act_tc_prefix_h12": Study("act_transfer_cube", 12, [0, 2, 4, 6, 8], _prefix_rows()[0], eval_overrides=TEST_EVAL,
                               comparison=_prefix_rows()[1],
                               note="ACT, h = 12, test episodes (eval.seed=2): REMAC with the decoder's prefix input"),
    "diffusion_tc": Study("diffusion_transfer_cube", 8, [0, 2, 4], _main_rows(),
                          note="diffusion, transfer cube, h = 8 (its sampler always starts from noise)"),
}


# ----------------------------------------------------------------------------- running

def _cfg(args: list[str], command: str):
    from remac_ft.config import load_config

    return load_config(args, command=command)


def _bench(recipe: str, base: str) -> Path:
    """Where the variants of one base live: runs/bench/<recipe>[/base_<tag>]."""
    return ROOT / "runs" / "bench" / recipe / (f"base_{base}" if base else "")


def base_dir(recipe: str, base: str = "") -> Path:
    """The base policy, pretrained (dataset included) if missing: runs/<recipe>/base for the
    recipe's own, runs/bench/<recipe>/base_<tag>/base for a BASES variant."""
    from remac_ft.checkpoint import CONFIG_FILE

    run = _bench(recipe, base) if base else ROOT / "runs" / recipe
    if not (run / "base" / CONFIG_FILE).exists():
        from remac_ft.training.pretrain import run_pretrain

        print(f"[study] pretraining the base of {recipe} into {run}: {' '.join(BASES[base]) or 'recipe'}")
        run_pretrain(_cfg([f"recipe={recipe}", f"run_dir={run}", *BASES[base]], "pretrain"))
    return run / "base"


def variant_dir(recipe: str, variant: str, seed: int, base: str = "") -> Path:
    """The finetuned variant's run directory (base linked in), finetuned if missing."""
    import os

    from remac_ft.checkpoint import CONFIG_FILE
    from remac_ft.remac.fit import run_finetune

    run = _bench(recipe, base) / f"{variant}_s{seed}"
    if (run / "remac" / CONFIG_FILE).exists():
        return run
    base_path = base_dir(recipe, base)
    run.mkdir(parents=True, exist_ok=True)
    link = run / "base"
    if not link.exists():
        link.symlink_to(os.path.relpath(base_path, run))  # a relative link: runs/ may move
    args = [f"recipe={recipe}", f"run_dir={run}", f"seed={seed}", *BASES[base]]
    overrides = VARIANTS[variant]
    if any("QMAX" in o for o in overrides):  # a value relative to the recipe's q_max
        q_max = _cfg(args, "fit").remac.q_max
        overrides = [o.replace("QMAX", str(q_max)) for o in overrides]
    cfg = _cfg([*args, *overrides], "fit")
    print(f"[study] finetuning {recipe} / {variant} (seed {seed}, base {base or 'recipe'}): "
          f"{' '.join(overrides) or 'recipe REMAC'}")
    run_finetune(cfg, base_path)
    return run


def _settings(study: Study, row: Row) -> dict:
    return {"horizon": study.horizon, "episodes": study.episodes,
            "overrides": sorted(study.eval_overrides + row.eval_overrides)}


def find_cells(run: Path, settings: dict) -> dict[tuple[str, int], dict]:
    """(method, d) -> figures, from every finished evaluation of ``run`` with these settings
    (each evaluation directory holds a ``study.json`` saying how it was made)."""
    cells = {}
    for side in sorted(run.glob("eval_*/study.json")):
        if json.loads(side.read_text()) != settings or not (side.parent / "results.json").exists():
            continue
        res = json.loads((side.parent / "results.json").read_text())
        for c in res["by_delay"]:
            cells[(c["method"], int(c["delay"]))] = {**c, "eval_dir": str(side.parent.relative_to(ROOT))}
    return cells


def _groups(study: Study) -> dict[tuple, list[Row]]:
    """Rows that share a variant, seed and eval overrides are one `run_eval` call."""
    groups: dict[tuple, list[Row]] = {}
    for r in study.rows:
        groups.setdefault((r.variant, r.seed, r.eval_overrides), []).append(r)
    return groups


def _run_dir(study: Study, row: Row) -> Path:
    return _bench(study.recipe, study.base) / f"{row.variant}_s{row.seed}"


def missing(study: Study, rows: list[Row]) -> tuple[list[str], list[int]]:
    """The methods and delays still to evaluate for this group (cells found elsewhere reused)."""
    have = find_cells(_run_dir(study, rows[0]), _settings(study, rows[0]))
    todo = [(r.method, d) for r in rows for d in study.delays if (r.method, d) not in have]
    return sorted({m for m, _ in todo}), sorted({d for _, d in todo})


def evaluate(study: Study, rows: list[Row]) -> None:
    import hashlib

    from remac_ft.execution.evaluate import run_eval
    from remac_ft.execution.report import write_json

    methods, delays = missing(study, rows)
    if not methods:
        return
    settings = _settings(study, rows[0])
    run = variant_dir(study.recipe, rows[0].variant, rows[0].seed, study.base)
    tag = hashlib.sha1(json.dumps([settings, methods, delays]).encode()).hexdigest()[:10]
    out = run / f"eval_{tag}"
    args = [f"recipe={study.recipe}", f"ckpt={run}", f"methods={','.join(methods)}",
            "delays=" + ",".join(map(str, delays)), f"horizons={study.horizon}",
            f"episodes={study.episodes}", f"eval.num_envs={study.num_envs}", f"out={out}",
            *settings["overrides"]]
    print("[study] remac-ft eval " + " ".join(args[1:]), flush=True)
    run_eval(_cfg(args, "eval"))
    write_json(out / "study.json", settings)


def collect(name: str, study: Study) -> dict:
    """Every row's per-d figures from the finished evaluations (missing cells are left out)."""
    rows = []
    keys = ("episodes", "successes", "success_rate", "success_ci", "mean_return", "steps_to_success",
            "switch_change", "jerk", "mean_true_delay", "mean_est_delay", "eval_dir")
    for r in study.rows:
        run = _run_dir(study, r)
        have = find_cells(run, _settings(study, r))
        meta = {}
        if (run / "remac" / "config.json").exists():
            meta = json.loads((run / "remac" / "config.json").read_text()).get("metrics", {})
        rows.append({"label": r.label, "variant": r.variant, "seed": r.seed, "method": r.method,
                     "eval_overrides": list(r.eval_overrides),
                     "finetune_wall_time_s": meta.get("wall_time_s") if r.method.startswith("remac") else None,
                     "cells": {str(d): {k: have[(r.method, d)].get(k) for k in keys}
                               for d in study.delays if (r.method, d) in have}})
    return {"study": name, "recipe": study.recipe, "base": BASES[study.base],
            "horizon": study.horizon, "delays": study.delays,
            "episodes": study.episodes, "eval_overrides": list(study.eval_overrides), "note": study.note,
            "variants": {v: VARIANTS[v] for v in sorted({r.variant for r in study.rows})},
            "command": f"python benchmarks/remac_study.py {name}", "rows": rows}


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


def comparison_rows(study: Study, res: dict) -> list[dict]:
    """The study's rows for method_comparison.json, training seeds pooled per (method, d)."""
    from remac_ft.studies.rows import pooled_row

    eval_seed = next((int(o.split("=")[1]) for o in study.eval_overrides if o.startswith("eval.seed=")), 0)
    policy = study.recipe.split("_")[0]
    task = study.recipe[len(policy) + 1:]
    out = []
    for method in dict.fromkeys(study.comparison.values()):
        rows = [r for r in res["rows"] if study.comparison.get(r["label"]) == method]
        for d in study.delays:
            cells = [(r["seed"], r["cells"][str(d)]) for r in rows if str(d) in r["cells"]]
            if cells:
                out.append({**pooled_row(cells, task=task, variant=study.variant, policy=policy, method=method,
                                         d=d, h=study.horizon),
                            "eval_seed": eval_seed, "command": res["command"]})
    return out


def report(name: str) -> dict:
    from remac_ft.execution.report import atomic_write, write_json

    res = collect(name, STUDIES[name])
    write_json(RESULTS / f"study_{name}.json", res)
    atomic_write(RESULTS / f"study_{name}.md", markdown(res))
    if any(r["cells"] for r in res["rows"]):
        plot(res, RESULTS / f"study_{name}.png")
    if STUDIES[name].comparison:
        from remac_ft.studies.rows import merge_rows

        merge_rows(comparison_rows(STUDIES[name], res), res["command"], path=RESULTS / "method_comparison.json")
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("studies", nargs="*", help=f"any of: {', '.join(STUDIES)}")
    p.add_argument("--list", action="store_true", help="list the studies, their rows and status")
    p.add_argument("--report", action="store_true", help="rebuild the reports of finished cells only")
    p.add_argument("--seed", type=int, default=None,
                   help="evaluate only the rows of this training seed (e.g. every seed 0 first); reports cover all")
    p.add_argument("--variant", default=None, help="evaluate only the rows of this finetune variant")
    a = p.parse_args(argv)
    unknown = [s for s in a.studies if s not in STUDIES]
    if unknown:
        p.error(f"unknown study {', '.join(unknown)}; valid studies: {', '.join(STUDIES)}")
    names = a.studies or list(STUDIES)
    if a.list:
        for n in names:
            s = STUDIES[n]
            print(f"{n}: {s.recipe}, h={s.horizon}, d={s.delays}, {s.episodes} episodes — {s.note}")
            for key, rows in _groups(s).items():
                done = not missing(s, rows)[0]
                print(f"  [{'x' if done else ' '}] {key[0]}_s{key[1]} {' '.join(key[2])}: "
                      + ", ".join(f"{r.label} ({r.method})" for r in rows))
        return 0
    for n in names:
        if not a.report:
            for rows in _groups(STUDIES[n]).values():
                if (a.seed is not None and rows[0].seed != a.seed) or (a.variant and rows[0].variant != a.variant):
                    continue
                evaluate(STUDIES[n], rows)
                report(n)
        print(markdown(report(n)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
