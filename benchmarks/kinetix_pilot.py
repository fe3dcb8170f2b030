"""Kinetix pilot figures on this machine (issue 16): simulator speed, PPO speed and the
expert's learning curve, the expert's solve rate on held-out episodes, and the projected
cost of the full pilot and of RTC's protocol.

    python benchmarks/kinetix_pilot.py speed  --level grasp_easy --batches 2,64
    python benchmarks/kinetix_pilot.py expert --level grasp_easy --expert runs/kinetix_experts/grasp_easy/seed_0
    python benchmarks/kinetix_pilot.py write  [--out benchmarks/results/kinetix.json]

``speed`` and ``expert`` each add their figures to ``runs/kinetix_pilot/figures.json``
(so a long measurement can be rerun alone); ``write`` turns them into the results file.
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

FIG = Path("runs/kinetix_pilot/figures.json")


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


def write(out: Path, command: str) -> dict:
    fig = _load()
    rows = []
    for key, e in sorted(fig.items()):
        if not key.startswith("expert:"):
            continue
        h = e["heldout"]
        steps = h.get("env_steps", e["env_steps"])  # the evaluated checkpoint's
        rows.append({"task": e["level"], "variant": f"pilot_expert_{steps}_steps", "policy": "ppo_expert",
                     "method": "expert (every step, no chunking)", "d": 0, "h": 1, "success": h["solve_rate"],
                     "ci_low": h["ci"][0], "ci_high": h["ci"][1], "episodes": h["episodes"], "seeds": h["seeds"],
                     "env_steps": steps, "train_wall_s": e["train_wall_s"]})
    proj = {}
    sps = [e["ppo_steps_per_s_steady"] for k, e in fig.items() if k.startswith("expert:")]
    if sps:
        s = float(np.mean(sps))
        proj = {"ppo_steps_per_s_used": round(s, 1),
                "rtc_protocol_hours (8 seeds x 12 levels x 65 M steps)": round(8 * 12 * 65e6 / s / 3600, 1),
                "issue_pilot_hours (4 levels x 2 seeds x 16 M steps)": round(4 * 2 * 16e6 / s / 3600, 1),
                "issue_pilot_hours (3 levels x 2 seeds x 10 M steps)": round(3 * 2 * 10e6 / s / 3600, 1),
                "one_level_first_sitting_hours (1 seed x 5 M steps)": round(5e6 / s / 3600, 1)}
    res = {"command": command, "commands": fig.get("commands", []), "rows": rows, "speed": {k: v for k, v in fig.items() if k.startswith("speed:")},
           "experts": {k: {kk: vv for kk, vv in v.items()} for k, v in fig.items() if k.startswith("expert:")},
           "projection": proj,
           "note": "micro pilot on a shared 2-core CPU (load averages recorded); no flow/REMAC rows: "
                   "no expert reached a qualifying solve rate in the pilot's budget"}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(res, indent=1))
    os.replace(tmp, out)
    print(json.dumps(proj, indent=1))
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("speed", "expert", "write"))
    ap.add_argument("--level", default="grasp_easy")
    ap.add_argument("--batches", default="2,64")
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--expert", type=Path)
    ap.add_argument("--episodes", type=int, default=256)
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--train-command")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/kinetix.json"))
    a = ap.parse_args(argv)
    fig = _load()
    if a.what == "speed":
        fig[f"speed:{a.level}"] = speed(a.level, [int(b) for b in a.batches.split(",")], a.steps)
    elif a.what == "expert":
        if a.expert is None:
            ap.error("expert needs --expert DIR")
        fig[f"expert:{a.level}:{a.expert}"] = expert(a.level, a.expert, a.episodes, a.num_envs, a.train_command)
    else:
        trains = [e["train_command"] for k, e in fig.items() if k.startswith("expert:") and e.get("train_command")]
        cmd = " && ".join([*trains, *[c.split(" --train-command")[0] for c in fig.get("commands", [])],
                           "python benchmarks/kinetix_pilot.py write"])
        write(a.out, cmd)
        return 0
    fig.setdefault("commands", []).append("python " + " ".join(sys.argv))
    _save(fig)
    return 0


if __name__ == "__main__":
    sys.exit(main())
