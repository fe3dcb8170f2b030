"""Kinetix pilot figures on this machine (issue 16): simulator speed, PPO speed and the
expert's learning curve, the expert's solve rate on held-out episodes, and the projected
cost of the full pilot and of RTC's protocol.

    python benchmarks/kinetix_pilot.py speed  --level grasp_easy --batches 2,64
    python benchmarks/kinetix_pilot.py expert --level grasp_easy --expert runs/kinetix_experts/grasp_easy/seed_0
    python benchmarks/kinetix_pilot.py scout  --level grasp_easy,car_launch,...  [--episodes 64]
    python benchmarks/kinetix_pilot.py policy --run runs/flow_kinetix_<level> [--eval-dir eval_fit | --eval-dir A,B,...]
    python benchmarks/kinetix_pilot.py write  [--out benchmarks/results/kinetix.json]   # = remac-ft study report kinetix
    python benchmarks/kinetix_pilot.py levels --level h17_unicycle,mjc_swimmer [--h 4]

``scout`` is the level choice's cheap pilot: the solve rate, return and episode length of an
untrained (freshly initialised, seed 0) PPO policy on each level. PPO on a sparse success
reward learns first where exploration already finds the goal sometimes.

``policy`` records the flow policy's evaluation (every method, d and h of one run's results;
several folders of one run pool into one entry, which supersedes an earlier entry of the same
level, run and method, here and in the committed file).
``levels`` prints the unweighted mean over the named levels, per method and d, of the results
file's ``pilot`` rows at one h (or ``mean``, RTC's mean over h), for the methods every level has.
``speed``, ``scout``, ``expert`` and ``policy`` each add their figures to
``runs/kinetix_pilot/figures.json`` (so a long measurement can be rerun alone); ``write``
turns them into the results file, keeping the figures the committed file already holds
(runs/ is empty on a new machine) unless a fresh one has the same key.
Train the expert first with ``remac-ft kinetix train-expert`` (its command and wall time
are recorded by ``expert --train-command``). Compile time is reported apart from
steady-state speed: one Kinetix physics step compiles in tens of seconds, once per batch
size, and the persistent cache keeps it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

FIG = Path("runs/kinetix_pilot/figures.json")  # the figures stage of studies/kinetix.yaml

from remac_ft.studies.figures import policy_id as _policy_id, policy_rows as _policy_rows  # noqa: E402,F401


def _load() -> dict:
    return json.loads(FIG.read_text()) if FIG.exists() else {}


def _save(d: dict) -> None:
    FIG.parent.mkdir(parents=True, exist_ok=True)
    tmp = FIG.with_name(FIG.name + ".tmp")
    tmp.write_text(json.dumps(d, indent=1))
    os.replace(tmp, FIG)


def _load_avg() -> list[float]:
    return [round(x, 1) for x in os.getloadavg()]


def speed(level: str, batches: list[int], steps: int) -> dict:
    import jax

    from remac_ft.kinetix.env import get_level

    t0 = time.time()
    lv = get_level(level)
    out = {"level": level, "setup_s": round(time.time() - t0, 1), "batches": {}}
    rng = np.random.default_rng(0)
    for n in batches:
        states, obs = lv.initial(n)
        keys = np.stack([np.asarray(jax.random.PRNGKey(i), np.uint32) for i in range(n)])
        frozen = np.zeros(n, bool)
        acts = rng.uniform(-1, 1, (steps + 1, n, lv.action_dim)).astype(np.float32)
        t0 = time.time()
        keys, states, obs, *_ = lv.step(keys, states, obs, acts[0], frozen, 0.1, True)
        jax.block_until_ready(obs)
        first = time.time() - t0
        t0 = time.time()
        for a in acts[1:]:
            keys, states, obs, *_ = lv.step(keys, states, obs, a, frozen, 0.1, True)
        jax.block_until_ready(obs)
        dt = time.time() - t0
        out["batches"][str(n)] = {"first_call_s": round(first, 1), "steps": steps * n,
                                  "env_steps_per_s": round(steps * n / dt, 1)}
        print(f"{level}: batch {n}: first call (compile or cache load) {first:.1f} s, "
              f"{steps * n / dt:.0f} env steps/s over {steps} batched steps", flush=True)
    out["load_avg"] = _load_avg()
    return out


def expert(level: str, expert_dir: Path, episodes: int, num_envs: int, train_command: str | None) -> dict:
    from remac_ft.kinetix.ppo import METRICS_FILE, evaluate_expert, expert_checkpoints, load_policy
    from remac_ft.seeds import eval_seeds

    lines = [json.loads(ln) for ln in (expert_dir / METRICS_FILE).read_text().splitlines() if ln]
    ckpts = expert_checkpoints(expert_dir)
    curve = [{"update": m["update"], "env_steps": m["env_steps"], "solve_rate": m["solve_rate"],
              "episodes": m["episodes"]} for _, m in ckpts]
    last = lines[-1]
    # a resumed run restarts wall_s at 0: sum the wall time of each run segment
    wall, prev = 0.0, None
    for m in lines:
        if prev is not None and m["wall_s"] < prev["wall_s"]:
            wall += prev["wall_s"]
        prev = m
    wall += prev["wall_s"]
    path, meta = ckpts[-1]
    t0 = time.time()
    seeds = eval_seeds(0, episodes)
    res = evaluate_expert(level, load_policy(path)[0], seeds, num_envs=num_envs)
    from remac_ft.execution.metrics import wilson_interval

    lo, hi = wilson_interval(res["solved"], res["episodes"])
    out = {
        "level": level, "expert_dir": str(expert_dir), "train_command": train_command,
        "updates": last["update"], "env_steps": last["env_steps"],
        "train_wall_s": round(wall, 1),  # kept updates only (work lost to an interruption not counted)
        "ppo_steps_per_s": round(last["env_steps"] / max(wall, 1e-9), 1),
        "ppo_steps_per_s_steady": round(float(np.median([
            (m["env_steps"] - p["env_steps"]) / max(m["wall_s"] - p["wall_s"], 1e-9)
            for p, m in zip(lines, lines[1:]) if m["wall_s"] > p["wall_s"]])), 1),
        "rollout_s_per_update": round(float(np.mean([m["rollout_s"] for m in lines[1:]] or [0])), 3),
        "learn_s_per_update": round(float(np.mean([m["learn_s"] for m in lines[1:]] or [0])), 3),
        "curve": curve,
        "heldout": {"checkpoint": path.name, "env_steps": meta["env_steps"], "episodes": res["episodes"], "solved": res["solved"],
                    "solve_rate": res["solved"] / res["episodes"], "ci": [lo, hi],
                    "mean_length": float(np.mean(res["lengths"])), "eval_wall_s": round(time.time() - t0, 1),
                    "seeds": f"eval_seeds(0, {episodes})"},
        "load_avg": _load_avg(),
    }
    print(f"{level} expert: {out['env_steps']:,} env steps in {out['train_wall_s']:.0f} s "
          f"({out['ppo_steps_per_s']:.0f} PPO steps/s); curve "
          + ", ".join(f"{c['env_steps'] // 1000}k:{c['solve_rate']:.2f}" for c in curve)
          + f"; held-out solve rate {out['heldout']['solve_rate']:.3f} [{lo:.3f}, {hi:.3f}] over {episodes}", flush=True)
    return out


def scout(level: str, episodes: int, num_envs: int) -> dict:
    import jax

    from remac_ft.kinetix.env import get_level
    from remac_ft.kinetix.ppo import evaluate_expert, init_params
    from remac_ft.seeds import eval_seeds

    t0 = time.time()
    lv = get_level(level)
    params = init_params(jax.random.PRNGKey(0), lv.obs_dim, lv.action_dim, 256)
    res = evaluate_expert(level, params, eval_seeds(0, episodes), num_envs=num_envs)
    out = {"level": level, "episodes": res["episodes"], "solved": res["solved"],
           "solve_rate": res["solved"] / res["episodes"], "mean_length": float(np.mean(res["lengths"])),
           "wall_s": round(time.time() - t0, 1), "load_avg": _load_avg()}
    print(f"{level}: untrained policy solves {res['solved']}/{res['episodes']}, mean length "
          f"{out['mean_length']:.0f} steps ({out['wall_s']:.0f} s incl. compile)", flush=True)
    return out


def policy(run: Path, eval_dir: str, command: str | None, rename: dict[str, str] | None = None,
           variant: str = "pilot", horizons: set[int] | None = None) -> dict:
    """The flow policy's evaluation cells of one run (``remac-ft fit``'s ``eval_fit`` or a
    ``remac-ft eval out=``), kept per method so ``write`` can pool them over h. ``eval_dir``
    may name several folders (comma-separated: a sweep run a delay at a time, or the rest of a
    sweep beside cells evaluated earlier); their cells are pooled per method, and they must
    share the evaluation's episodes, seed and noise (else the pooled mean would mix protocols);
    a (method, d, h) in two folders must have the same result (a rerun of the same seeded
    evaluation, counted once), else it is an error. With ``rename`` (harness method -> row
    name), only those methods are kept, under their row names (a second finetune of the same
    base, e.g. ``remac`` -> ``remac_best``). With ``horizons``, only the cells at those h are
    kept (a level's rows at one h while its full sweep lives in another results file).
    ``variant`` is the rows' ``variant`` (``pilot``; another name keeps an earlier version of a
    level's pilot beside the current one, e.g. its one-seed base)."""
    dirs = [d for d in eval_dir.split(",") if d.strip()]
    results = [(d, json.loads((run / d / "results.json").read_text())) for d in dirs]
    proto = lambda r: {k: r["config"].get(k) for k in ("seed", "episodes", "action_noise_std")}  # noqa: E731
    for d, r in results[1:]:
        if proto(r) != proto(results[0][1]):
            raise SystemExit(f"{run / d}: evaluated with {proto(r)}, {run / dirs[0]} with {proto(results[0][1])}; "
                             "pool only folders of one protocol")
    out, seen = {}, {}
    for d, res in results:
        for c in res["cells"]:
            m = c["method"]
            if (rename is not None and m not in rename) or (horizons is not None and c["horizon"] not in horizons):
                continue
            cell = (m, c["delay"], c["horizon"])
            got = (c["episodes"], c["successes"])
            if cell in seen:
                if seen[cell][1] != got:
                    raise SystemExit(f"method {m} at d={c['delay']}, h={c['horizon']} is in both {seen[cell][0]} and {d} "
                                     f"with different results ({seen[cell][1]} vs {got} episodes, successes)")
                continue  # the same evaluation run twice (a sweep that repeats a cell): counted once
            seen[cell] = (d, got)
            e = out.setdefault(m, {"level": res["task"]["name"].removeprefix("kinetix_"), "run": str(run),
                                   "eval": ",".join(dirs), "method": (rename or {}).get(m, m), "variant": variant,
                                   "config": res["config"], "command": command, "cells": []})
            e["cells"].append({k: c[k] for k in ("delay", "horizon", "episodes", "successes", "success_rate")})
    for m, e in out.items():
        cells = e["cells"] = sorted(e["cells"], key=lambda c: (c["delay"], c["horizon"]))
        print(f"{run.name} {m}: " + ", ".join(
            f"d={d} {np.mean([c['success_rate'] for c in cells if c['delay'] == d]):.3f}"
            for d in sorted({c["delay"] for c in cells})) + " (unweighted mean over h)", flush=True)
    return out


def level_mean(rows: list[dict], levels: list[str], h, variant: str = "pilot") -> dict[str, dict[int, float]]:
    """method -> d -> the unweighted mean over ``levels`` of the success at ``h``; only methods
    and delays that every level has (a mean over fewer levels would not be the same figure) and,
    for ``h="mean"``, whose levels' means cover the same horizons (h = 4 alone on one level and
    RTC's whole sweep on another are not one figure)."""
    sel = [r for r in rows if r.get("variant") == variant and r.get("policy") == "flow" and r["h"] == h]
    cell = {(r["task"], r["method"], r["d"]): r["success"] for r in sel}
    hs = {(r["task"], r["method"], r["d"]): tuple(r.get("horizons", [])) for r in sel}
    missing = [lv for lv in levels if not any(k[0] == lv for k in cell)]
    if missing:
        raise SystemExit(f"no {variant} rows at h={h} for {', '.join(missing)}; run `policy` for them first")
    out = {}
    for m in sorted({k[1] for k in cell}):
        ds = sorted({k[2] for k in cell if k[1] == m})
        per = {d: [cell.get((lv, m, d)) for lv in levels] for d in ds
               if len({hs.get((lv, m, d)) for lv in levels}) == 1}
        per = {d: float(np.mean(v)) for d, v in per.items() if None not in v}
        if per:
            out[m] = per
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("speed", "expert", "scout", "policy", "write", "levels"))
    ap.add_argument("--level", default="grasp_easy")
    ap.add_argument("--batches", default="2,64")
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--expert", type=Path)
    ap.add_argument("--episodes", type=int, default=256)
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--train-command")
    ap.add_argument("--run", type=Path, help="policy: the run directory of `remac-ft fit recipe=flow_kinetix_...`")
    ap.add_argument("--eval-dir", default="eval_fit", help="policy: the evaluation folder(s) under --run, comma-separated "
                                                          "to pool cells of one protocol")
    ap.add_argument("--rename", help="policy: keep only these methods, renamed (harness=row, comma-separated), "
                                     "e.g. remac=remac_best for a second finetune of the same base")
    ap.add_argument("--variant", default="pilot", help="policy: the rows' variant (default pilot)")
    ap.add_argument("--horizons", help="policy: keep only the cells at these h (comma-separated)")
    ap.add_argument("--h", default="4", help="levels: the horizon (an integer, or mean)")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/kinetix.json"))
    a = ap.parse_args(argv)
    if a.what == "levels":
        levels = [lv for lv in a.level.split(",") if lv]
        h = a.h if a.h == "mean" else int(a.h)
        table = level_mean(json.loads(a.out.read_text())["rows"], levels, h)
        ds = sorted({d for per in table.values() for d in per})
        print(f"unweighted mean over {len(levels)} levels ({', '.join(levels)}), h = {h}")
        print("| method | " + " | ".join(f"d={d}" for d in ds) + " |")
        print("|---|" + "---|" * len(ds))
        for m, per in table.items():
            print(f"| {m} | " + " | ".join(f"{per[d]:.3f}" if d in per else "–" for d in ds) + " |")
        return 0
    fig = _load()
    if a.what == "speed":
        fig[f"speed:{a.level}"] = speed(a.level, [int(b) for b in a.batches.split(",")], a.steps)
    elif a.what == "scout":
        for lvl in a.level.split(","):
            fig[f"scout:{lvl}"] = scout(lvl, a.episodes, a.num_envs)
            _save(fig)
    elif a.what == "policy":
        if a.run is None:
            ap.error("policy needs --run DIR")
        rename = None
        if a.rename:
            try:
                rename = dict(kv.split("=", 1) for kv in a.rename.split(","))
            except ValueError:
                ap.error(f"--rename takes harness=row pairs, e.g. remac=remac_best; got {a.rename!r}")
        hs = {int(h) for h in a.horizons.split(",")} if a.horizons else None
        for m, e in policy(a.run, a.eval_dir, a.train_command, rename, a.variant, hs).items():
            for k in [k for k, v in fig.items() if k.startswith("policy:") and _policy_id(v) == _policy_id(e)]:
                del fig[k]  # superseded: the same rows from fewer cells
            fig[f"policy:{e['level']}:{a.run}:{e['method']}"] = e
    elif a.what == "expert":
        if a.expert is None:
            ap.error("expert needs --expert DIR")
        fig[f"expert:{a.level}:{a.expert}"] = expert(a.level, a.expert, a.episodes, a.num_envs, a.train_command)
    else:  # `write`: the engine's report of the figures stage (`remac-ft study report kinetix`)
        from remac_ft.studies.figures import report
        from remac_ft.studies.spec import load

        res = report(load("kinetix"), Path("."), "pilot", out=a.out, figures=FIG)
        print(json.dumps(res["projection"], indent=1))
        return 0
    fig.setdefault("commands", []).append("python " + " ".join(sys.argv))
    _save(fig)
    return 0


if __name__ == "__main__":
    sys.exit(main())
