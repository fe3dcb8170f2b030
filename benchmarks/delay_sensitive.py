"""Calibration and tables of the delay-sensitive variants (SPEC section 8; remac_ft.variants).

    python benchmarks/delay_sensitive.py --list            # the stages and what is done
    python benchmarks/delay_sensitive.py pilot             # run (or resume) a stage
    python benchmarks/delay_sensitive.py --report          # only rebuild the results file
    python benchmarks/delay_sensitive.py STAGE --part 0/2 & python benchmarks/delay_sensitive.py STAGE --part 1/2
                                                           # two processes share a stage's evaluations

A stage is a list of *evaluations*: (policy run, method, d, the h list, eval overrides).
Each one is a ``remac-ft eval`` (``run_eval``) into its own directory under the run,
``RUN/eval_ds/<stage>_<tag>/results.json``; a finished one is skipped, so a stage can be
stopped and resumed. The runs are made with ``remac-ft pretrain``
(the commands are in ``RUNS``; a missing base is pretrained first, resuming an interrupted
one).

Seeds: calibration (every choice of noise, mixture, motion) uses the *validation*
evaluation seeds ``eval.seed=VALIDATION_EVAL_SEED``; final tables use
``eval.seed=TEST_EVAL_SEED``, which nothing was tuned on. Both ranges are disjoint from the
data seeds (``remac_ft.seeds``).

Rows of ``benchmarks/results/delay_sensitive.json``: one per (run, method, d, h) and one
per (stage, run, method, d) with ``h = "mean"`` (successes pooled over the evaluated h, listed
in ``horizons``, from all of that stage's evaluations; one Wilson interval:
``remac_ft.execution.metrics.mean_over_horizons``).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
OUT = ROOT / "benchmarks" / "results" / "delay_sensitive.json"
VALIDATION_EVAL_SEED = 1
TEST_EVAL_SEED = 2


@dataclass(frozen=True)
class Run:
    recipe: str
    run_dir: str  # relative to the repository root
    seed: int  # training seed
    pretrain: str  # the command that makes it
    finetune: str = ""  # for REMAC rows: the command that makes RUN/remac (after RUN/base exists)


RUNS = {
    "flow_pilot": Run("flow_transfer_cube_dyn", "runs/pilot_flow_dyn", 0,
                      "remac-ft pretrain recipe=flow_transfer_cube_dyn pretrain.max_steps=3000 "
                      "pretrain.val_every=500 run_dir=runs/pilot_flow_dyn"),
    "diffusion_pilot": Run("diffusion_transfer_cube_dyn", "runs/pilot_diffusion_dyn", 0,
                           "remac-ft pretrain recipe=diffusion_transfer_cube_dyn pretrain.max_steps=3000 "
                           "pretrain.val_every=500 run_dir=runs/pilot_diffusion_dyn"),
    # mechanism: one property removed at a time (same recipe, noise and training length)
    "flow_static_mm": Run("flow_transfer_cube_dyn", "runs/pilot_flow_static_mm", 0,
                          "remac-ft pretrain recipe=flow_transfer_cube_dyn task.name=transfer_cube "
                          "data.dir=data/ds_static_mm pretrain.max_steps=3000 pretrain.val_every=500 "
                          "run_dir=runs/pilot_flow_static_mm"),
    "flow_moving_ref": Run("flow_transfer_cube_dyn", "runs/pilot_flow_moving_ref", 0,
                           "remac-ft pretrain recipe=flow_transfer_cube_dyn data.strategies=ref "
                           "data.dir=data/ds_moving_ref pretrain.max_steps=3000 pretrain.val_every=500 "
                           "run_dir=runs/pilot_flow_moving_ref"),
    "diffusion_moving_ref": Run("diffusion_transfer_cube_dyn", "runs/pilot_diffusion_moving_ref", 0,
                                "remac-ft pretrain recipe=diffusion_transfer_cube_dyn data.strategies=ref "
                                "data.dir=data/ds_moving_ref pretrain.max_steps=3000 pretrain.val_every=500 "
                                "run_dir=runs/pilot_diffusion_moving_ref"),
    "flow_6k": Run("flow_transfer_cube_dyn", "runs/ds_flow_dyn_6k", 0,
                   "remac-ft pretrain recipe=flow_transfer_cube_dyn pretrain.max_steps=6000 "
                   "pretrain.val_every=1000 run_dir=runs/ds_flow_dyn_6k"),
    # the calibrated candidate (moving cube, ref only, noise 0.02) at the recipe's full length
    "flow_moving_ref_full": Run("flow_transfer_cube_dyn", "runs/ds_flow_moving_ref_full", 0,
                                "remac-ft pretrain recipe=flow_transfer_cube_dyn data.strategies=ref "
                                "data.dir=data/ds_moving_ref seed=0 run_dir=runs/ds_flow_moving_ref_full"),
    # its second training seed (same data, same 8000 steps)
    "flow_moving_ref_full_s1": Run("flow_transfer_cube_dyn", "runs/ds_flow_moving_ref_full_s1", 1,
                                   "remac-ft pretrain recipe=flow_transfer_cube_dyn data.strategies=ref "
                                   "data.dir=data/ds_moving_ref seed=1 run_dir=runs/ds_flow_moving_ref_full_s1"),
    # its third training seed (benchmarks/method_comparison.py pools seeds 0-2)
    "flow_moving_ref_full_s2": Run("flow_transfer_cube_dyn", "runs/ds_flow_moving_ref_full_s2", 2,
                                   "remac-ft pretrain recipe=flow_transfer_cube_dyn data.strategies=ref "
                                   "data.dir=data/ds_moving_ref seed=2 run_dir=runs/ds_flow_moving_ref_full_s2"),
    # the same variant with the recipe's full-length diffusion base (issue 12's second policy)
    "diffusion_moving_ref_full": Run("diffusion_transfer_cube_dyn", "runs/ds_diffusion_moving_ref_full", 0,
                                     "remac-ft pretrain recipe=diffusion_transfer_cube_dyn data.strategies=ref "
                                     "data.dir=data/ds_moving_ref seed=0 run_dir=runs/ds_diffusion_moving_ref_full"),
    # its second and third training seeds (benchmarks/method_comparison.py stage diffusion_dyn)
    "diffusion_moving_ref_full_s1": Run("diffusion_transfer_cube_dyn", "runs/ds_diffusion_moving_ref_full_s1", 1,
                                        "remac-ft pretrain recipe=diffusion_transfer_cube_dyn data.strategies=ref "
                                        "data.dir=data/ds_moving_ref seed=1 run_dir=runs/ds_diffusion_moving_ref_full_s1"),
    "diffusion_moving_ref_full_s2": Run("diffusion_transfer_cube_dyn", "runs/ds_diffusion_moving_ref_full_s2", 2,
                                        "remac-ft pretrain recipe=diffusion_transfer_cube_dyn data.strategies=ref "
                                        "data.dir=data/ds_moving_ref seed=2 run_dir=runs/ds_diffusion_moving_ref_full_s2"),
    # the recipe's REMAC (3000 steps) on the seed-0 full base: RUN/base is a copy of runs/ds_flow_moving_ref_full/base
    "flow_moving_ref_full_remac": Run("flow_transfer_cube_dyn", "runs/ds_flow_moving_ref_full_remac", 0,
                                      "cp -r runs/ds_flow_moving_ref_full/base runs/ds_flow_moving_ref_full_remac/base",
                                      "remac-ft fit recipe=flow_transfer_cube_dyn data.strategies=ref remac.preset=paper "
                                      "data.dir=data/ds_moving_ref seed=0 run_dir=runs/ds_flow_moving_ref_full_remac "
                                      "eval.delays=4 eval.horizons=4 eval.episodes=15 eval.num_envs=15"),
}


@dataclass(frozen=True)
class Eval:
    run: str  # a key of RUNS
    method: str
    delay: int
    horizons: tuple[int, ...]
    overrides: tuple[str, ...] = ()
    tag: str = ""  # names the overrides in the row's "variant"

    def name(self) -> str:
        hs = "-".join(map(str, self.horizons))
        return f"{self.method.replace('+', '_')}_d{self.delay}_h{hs}" + (f"_{self.tag}" if self.tag else "")


@dataclass
class Stage:
    note: str
    evals: list[Eval]
    episodes: int = 30
    eval_seed: int = VALIDATION_EVAL_SEED
    status: str = "pilot"
    extra: tuple[str, ...] = field(default_factory=tuple)


def _pilot(run: str) -> list[Eval]:
    return [
        Eval(run, "sync", 0, (4, 8)),
        Eval(run, "naive", 4, (4,)),
        # which property makes the drop: the same cells without the execution noise
        Eval(run, "sync", 0, (4,), ("eval.action_noise_std=0",), "no_noise"),
        Eval(run, "naive", 4, (4,), ("eval.action_noise_std=0",), "no_noise"),
    ]


def _base_method_cells(run: str, chunk: int = 8, methods: tuple[str, ...] = ("te", "rtc", "bid")) -> list[Eval]:
    """te, rtc, bid at d = 1..4, every valid h; the h = d cells and their neighbours first, all methods per cell."""
    cells = [(4, 4), (2, 2), (2, 3), (3, 3), (3, 4), (1, 1), (1, 2)]
    cells += [(d, h) for d in (1, 2, 3) for h in range(max(1, d), chunk - d + 1) if (d, h) not in cells]
    return [Eval(run, m, d, (h,)) for d, h in cells for m in methods]


def _full_cells(run: str, chunk: int = 8) -> list[Eval]:
    """Every valid (method, d, h) cell of sync d = 0 and naive d = 1..4, one evaluation per h, in priority order."""
    order = [("sync", 0, 4), ("sync", 0, 8), ("naive", 4, 4)] + [("naive", 2, h) for h in range(2, chunk - 1)]
    order += [("sync", 0, h) for h in range(1, chunk + 1)]
    order += [("naive", d, h) for d in (1, 3) for h in range(max(1, d), chunk - d + 1)]
    seen: list[tuple[str, int, int]] = []
    for c in order:
        if c not in seen:
            seen.append(c)
    return [Eval(run, m, d, (h,)) for m, d, h in seen]


STAGES = {
    "pilot": Stage("reduced bases (3000 steps), a few cells, validation seeds",
                   _pilot("flow_pilot") + _pilot("diffusion_pilot")),
    "mechanism": Stage("flow pilot bases without the motion (resting cube) or without the mixture (ref only)",
                       [Eval(r, m, d, (4,)) for r in ("flow_static_mm", "flow_moving_ref")
                        for m, d in (("sync", 0), ("naive", 4))]),
    "candidate": Stage("the best pilot base (moving cube, ref only): more cells",
                       [Eval("flow_moving_ref", "sync", 0, (8,)), Eval("flow_moving_ref", "naive", 2, (4,))]),
    "candidate_diffusion": Stage("the candidate variant (moving cube, ref only) with a diffusion pilot base",
                                 [Eval("diffusion_moving_ref", m, d, hs) for m, d, hs in
                                  (("sync", 0, (4, 8)), ("naive", 2, (4,)), ("naive", 4, (4,)))]),
    # fresh test seeds for the candidate chosen above (nothing was tuned on eval.seed=2)
    "candidate_test": Stage("the candidate's flow pilot base on the test seeds, 100 episodes a cell",
                            [Eval("flow_moving_ref", m, d, hs) for m, d, hs in
                             (("sync", 0, (4, 8)), ("naive", 2, (4,)), ("naive", 4, (4,)))],
                            episodes=100, eval_seed=TEST_EVAL_SEED, status="pilot (test seeds)"),
    # the candidate's full-length base (8000 steps) on the test seeds: sync d = 0 and naive d = 1..4 at
    # every valid h (P = 8: h from max(1, d) to P - d), the most telling cells first
    "full_flow_test": Stage("the candidate's full-length flow base (8000 steps) on the test seeds, every valid h",
                            _full_cells("flow_moving_ref_full"), episodes=100, eval_seed=TEST_EVAL_SEED,
                            status="pilot (test seeds, one training seed)"),
    "full_diffusion_test": Stage("the candidate's full-length diffusion base (8000 steps) on the test seeds, every valid h",
                                 _full_cells("diffusion_moving_ref_full"), episodes=100, eval_seed=TEST_EVAL_SEED,
                                 status="pilot (test seeds, one training seed)"),
    "full_flow_base_methods": Stage("te, rtc, bid on the full-length flow base (seed 0), d = 1..4, every valid h (test seeds)",
                                    _base_method_cells("flow_moving_ref_full"), episodes=100,
                                    eval_seed=TEST_EVAL_SEED, status="pilot (test seeds, one training seed)"),
    "full_flow_test_s1": Stage("full_flow_test's cells on the second training seed (1) of the full-length flow base",
                               _full_cells("flow_moving_ref_full_s1"), episodes=100, eval_seed=TEST_EVAL_SEED,
                               status="pilot (test seeds, second training seed)"),
    "full_flow_remac": Stage("the recipe's REMAC on the full-length flow base (seed 0), d = 1..4 at h = d and d + 1",
                             [Eval("flow_moving_ref_full_remac", "remac", d, (h,))
                              for d, h in ((4, 4), (2, 2), (2, 3), (3, 3), (3, 4), (1, 1), (1, 2))],
                             episodes=100, eval_seed=TEST_EVAL_SEED, status="pilot (test seeds, one training seed)"),
    # why naive fails only at h = d on the full base: the same cells without the execution noise
    "full_flow_hd": Stage("the full-length flow base without the execution noise at h = d and a neighbour (test seeds)",
                          [Eval("flow_moving_ref_full", m, d, (h,), ("eval.action_noise_std=0",), "no_noise")
                           for m, d, h in (("naive", 2, 2), ("naive", 4, 4), ("naive", 2, 3), ("sync", 0, 2),
                                           ("naive", 3, 3))],
                          episodes=100, eval_seed=TEST_EVAL_SEED, status="pilot (test seeds, one training seed)"),
    # does the h = d failure need the motion? the resting-cube pilot base (and the moving one) at h = d vs h = d + 1
    "hd_pilot_bases": Stage("the pilot bases (resting cube with the mixture; moving cube, ref only) at h = d and h = d + 1",
                            [Eval(r, m, d, (h,)) for r in ("flow_static_mm", "flow_moving_ref")
                             for m, d, h in (("naive", 2, 2), ("naive", 2, 3), ("sync", 0, 2), ("sync", 0, 3))],
                            episodes=100, eval_seed=TEST_EVAL_SEED, status="pilot (test seeds)"),
    "pilot6k": Stage("a longer flow base (6000 of the recipe's 8000 steps), the pilot cells + naive d = 2",
                     _pilot("flow_6k") + [Eval("flow_6k", "naive", 2, (4,))]),
}


def _eval_dir(stage: str, ev: Eval) -> Path:
    return ROOT / RUNS[ev.run].run_dir / "eval_ds" / f"{stage}_{ev.name()}"


def _args(stage: str, st: Stage, ev: Eval) -> list[str]:
    r = RUNS[ev.run]
    # no recipe=: the run's own resolved recipe (RUN/base/recipe.yaml) is the starting point
    return [f"ckpt={ROOT / r.run_dir}", f"methods={ev.method}", f"delays={ev.delay}",
            f"horizons={','.join(map(str, ev.horizons))}", f"eval.episodes={st.episodes}",
            f"eval.seed={st.eval_seed}", "eval.num_envs=15", "eval.stop_on_success=true", f"out={_eval_dir(stage, ev)}", *st.extra, *ev.overrides]


def run_stage(stage: str, only: list[str] | None = None, part: tuple[int, int] = (0, 1)) -> None:
    from remac_ft.config.loader import load_config
    from remac_ft.execution.evaluate import run_eval

    st = STAGES[stage]
    k, n = part  # this process's share: the evaluations with index % n == k (parallel processes)
    for i, ev in enumerate(st.evals):
        if (only and ev.run not in only) or i % n != k:
            continue
        if (_eval_dir(stage, ev) / "results.json").exists():
            print(f"[done] {stage} {ev.run} {ev.name()}")
            continue
        if not (ROOT / RUNS[ev.run].run_dir / "base" / "recipe.yaml").exists():
            # the base first (its data too, if missing); resume=true picks up an interrupted one
            cmd = shlex.split(RUNS[ev.run].pretrain)
            cmd += ["resume=true"] if cmd[0] == "remac-ft" else []
            print(f"[pretrain] {' '.join(cmd)}", flush=True)
            if cmd[0] == "cp":
                (ROOT / RUNS[ev.run].run_dir).mkdir(parents=True, exist_ok=True)
            subprocess.run(cmd, cwd=ROOT, check=True)
        if RUNS[ev.run].finetune and not (ROOT / RUNS[ev.run].run_dir / "remac").is_dir():
            cmd = shlex.split(RUNS[ev.run].finetune)  # `remac-ft fit`: the finetune and a small eval_fit check
            print(f"[finetune] {' '.join(cmd)}", flush=True)
            subprocess.run(cmd, cwd=ROOT, check=True)
        print(f"[eval] {stage} {ev.run} {ev.name()}", flush=True)
        run_eval(load_config(_args(stage, st, ev), command="eval"))


def collect() -> dict:
    from remac_ft.execution.metrics import mean_over_horizons

    rows, statuses, done = [], set(), []
    groups: dict[tuple, tuple[dict, list[dict]]] = {}  # (stage, run, tag, method, d) -> (row keys, cells)
    for stage, st in STAGES.items():
        for ev in st.evals:
            f = _eval_dir(stage, ev) / "results.json"
            if not f.exists():
                continue
            statuses.add(st.status)
            if stage not in done:
                done.append(stage)
            res = json.loads(f.read_text())
            r = RUNS[ev.run]
            key = {"task": res["task"]["name"], "variant": ev.run + (f"+{ev.tag}" if ev.tag else ""),
                   "policy": res["policies"]["base"], "method": ev.method, "stage": stage,
                   "eval_seed": st.eval_seed, "seeds": [r.seed], "run": r.run_dir,
                   "action_noise_std": res["config"]["action_noise_std"]}
            cells = [c for c in res["cells"] if c["method"] == ev.method]
            for c in cells:
                rows.append({**key, "d": c["delay"], "h": c["horizon"], "success": c["success_rate"],
                             "ci_low": c["success_ci"][0], "ci_high": c["success_ci"][1],
                             "episodes": c["episodes"], "switch_change": c.get("switch_change")})
            # the "mean" row pools every evaluation of the same (stage, run, tag, method, d): one h each or several
            groups.setdefault((stage, ev.run, ev.tag, ev.method, ev.delay), (key, []))[1].extend(cells)
    for (_, _, _, _, d), (key, cells) in groups.items():
        if cells:
            m = mean_over_horizons(cells)
            rows.append({**key, "d": d, "h": "mean", "horizons": sorted(c["horizon"] for c in cells),
                         "success": m["success_rate"], "ci_low": m["success_ci"][0],
                         "ci_high": m["success_ci"][1], "episodes": m["episodes"],
                         "switch_change": m.get("switch_change")})
    status = "final" if statuses == {"final"} else "pilot"  # reduced bases: never final here
    cmd = "python benchmarks/delay_sensitive.py " + " ".join(done)  # the stages the rows come from
    return {"command": cmd, "status": status, "pretrain": {k: v.pretrain for k, v in RUNS.items()},
            "finetune": {k: v.finetune for k, v in RUNS.items() if v.finetune},
            "validation_eval_seed": VALIDATION_EVAL_SEED, "test_eval_seed": TEST_EVAL_SEED, "rows": rows}


def write(res: dict) -> None:
    OUT.parent.mkdir(parents=True, exist_ok=True)
    tmp = OUT.with_name(f"{OUT.name}.{os.getpid()}.tmp")  # parallel --part processes each write their own
    tmp.write_text(json.dumps(res, indent=1) + "\n")
    os.replace(tmp, OUT)


def markdown(res: dict) -> str:
    lines = ["| run | variant | method | d | h | success [95% Wilson] | episodes |", "|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        lines.append(f"| {r['run']} | {r['variant']} | {r['method']} | {r['d']} | {r['h']} | "
                     f"{r['success']:.2f} [{r['ci_low']:.2f}, {r['ci_high']:.2f}] | {r['episodes']} |")
    return "\n".join(lines)


def parse_share(text: str, flag: str) -> tuple[int, int] | None:
    """K/N (this process's share of N) from a command-line flag; None after printing the error."""
    try:
        k, n = map(int, text.split("/"))
        assert 0 <= k < n
    except (ValueError, AssertionError):
        print(f"{flag} {text!r}: expected K/N with 0 <= K < N, e.g. {flag} 0/2", file=sys.stderr)
        return None
    return k, n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("stages", nargs="*", help=f"stages to run: {', '.join(STAGES)}")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--report", action="store_true")
    ap.add_argument("--run", action="append", help="only the evaluations of this RUNS key (repeatable)")
    ap.add_argument("--part", default="0/1", help="K/N: only every N-th evaluation from the K-th (run N processes)")
    a = ap.parse_args(argv)
    share = parse_share(a.part, "--part")
    if share is None:
        return 2
    k, n = share
    if a.list:
        for name, st in STAGES.items():
            done = sum((_eval_dir(name, ev) / "results.json").exists() for ev in st.evals)
            print(f"{name}: {st.note}; {done}/{len(st.evals)} evaluations done")
        return 0
    bad = [s for s in a.stages if s not in STAGES]
    if bad:
        print(f"unknown stage(s) {bad}; stages: {', '.join(STAGES)}", file=sys.stderr)
        return 2
    for s in a.stages:
        run_stage(s, a.run, (k, n))
        write(collect())  # after every stage, so an interrupted call keeps what is done
    res = collect()
    write(res)
    print(markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
