"""Evaluation throughput and per-chunk latency (a script, not a test).

Prints
1. the raw physics rate of one AlohaEnv (env steps/s, constant action),
2. the evaluation rate of state-based ``naive`` with N lockstep episodes in worker
   processes (env steps/s, policy calls included),
3. the per-chunk latency at batch 1 of naive (method "none") vs RTC (guided sampling,
   one vector-Jacobian product per integration step) and REMAC's "hold".

    python benchmarks/eval_throughput.py                      # a freshly built tiny flow policy
    python benchmarks/eval_throughput.py --ckpt runs/NAME     # the base policy of a run
    python benchmarks/eval_throughput.py --json benchmarks/results/eval_throughput.json
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import numpy as np
import torch

from remac_ft.envs.aloha import AlohaEnv, state_dim, state_vector
from remac_ft.envs.vector import VectorAlohaEnv
from remac_ft.execution.executor import run_episodes
from remac_ft.execution.report import atomic_write
from remac_ft.execution.strategies import make_strategy, rtc_weights
from remac_ft.execution.toy import identity_stats
from remac_ft.policies.runner import PolicyRunner
from remac_ft.seeds import eval_seeds


def tiny_flow(task: str):
    from remac_ft.policies import FlowConfig, FlowPolicy, ShapeMeta

    env = AlohaEnv(task)
    obs, _ = env.reset(0)
    pol = FlowPolicy(FlowConfig(chunk_size=16, dim=64, num_layers=2, num_steps=10),
                     ShapeMeta(state_dim(task, "state"), 14))
    stats = identity_stats(pol.shape_meta.state_dim, 14, action_mean=obs["qpos"])
    stats["action_std"] = torch.full((14,), 0.01)  # untrained: keep its random chunks near the start pose
    return pol, stats


def physics_rate(task: str, steps: int) -> float:
    env = AlohaEnv(task)
    obs, _ = env.reset(0)
    a = obs["qpos"].copy()
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(a)
    return steps / (time.perf_counter() - t0)


def eval_rate(runner, task: str, n_envs: int, workers: int, steps: int, h: int, d: int) -> float:
    with VectorAlohaEnv(n_envs, workers, task, episode_len=steps) as env:
        strat = make_strategy("naive", runner)
        seeds = eval_seeds(0, n_envs)
        run_episodes(env, strat, seeds, horizon=h, delay=d, episode_len=5)  # warm up
        t0 = time.perf_counter()
        run_episodes(env, strat, seeds, horizon=h, delay=d, episode_len=steps)
        return n_envs * steps / (time.perf_counter() - t0)


def chunk_latency(runner, task: str, h: int, d: int, repeats: int) -> dict:
    env = AlohaEnv(task)
    obs, _ = env.reset(eval_seeds(0, 1)[0])
    o = {"state": state_vector(obs, "state")[None]}
    p = runner.chunk_size
    prev = runner.predict(o, None, 0, method="none")
    prefix = np.zeros_like(prev)
    prefix[:, : p - h] = prev[:, h:]
    w = torch.as_tensor(rtc_weights(p, h, d))
    calls = {
        "naive": lambda: runner.predict(o, None, 0, method="none"),
        "remac(hold)": lambda: runner.predict(o, prefix, d, method="hold", prefix_len=p - h),
    }
    if "rtc" in runner.policy.supported_methods:
        calls["rtc"] = lambda: runner.predict(o, prefix, d, method="rtc", prefix_len=p - h, rtc_weights=w)
    out = {}
    for name, fn in calls.items():
        fn()
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        out[name] = 1000 * statistics.median(times)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ckpt", help="a run directory or checkpoint (default: a fresh tiny flow policy)")
    ap.add_argument("--task", default="transfer_cube")
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--steps", type=int, default=200, help="env steps per episode in the eval-rate run")
    ap.add_argument("--h", type=int, default=4)
    ap.add_argument("--d", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1,
                    help="torch intra-op threads (eval's default eval.torch_threads=1; 0 = torch's default)")
    ap.add_argument("--json", help="also write the numbers to this JSON file")
    args = ap.parse_args()
    torch.manual_seed(0)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    if args.ckpt:
        from remac_ft.runs import load_run

        run = load_run(args.ckpt)
        if run.task.get("obs") != "state":
            raise SystemExit("this benchmark measures state-based evaluation; the run uses pixels")
        policy, stats = run.base or run.remac
        task, source = run.task["name"], args.ckpt
    else:
        (policy, stats), task, source = tiny_flow(args.task), args.task, "tiny flow (dim 64, 2 layers, P=16, n=10)"
    runner = PolicyRunner(policy, stats)
    res = {
        "policy": source, "task": task, "torch_threads": torch.get_num_threads(),
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "physics_steps_per_s": physics_rate(task, 400),
        "eval_naive_steps_per_s": eval_rate(runner, task, args.envs, args.workers, args.steps, args.h, args.d),
        "chunk_latency_ms_batch1": chunk_latency(runner, task, args.h, args.d, args.repeats),
        "settings": {"envs": args.envs, "workers": args.workers, "steps": args.steps, "h": args.h, "d": args.d},
    }
    print(f"policy: {source}; task {task}; torch threads {res['torch_threads']}")
    print(f"raw physics, 1 AlohaEnv:              {res['physics_steps_per_s']:8.0f} env steps/s")
    print(f"eval naive, {args.envs} envs / {args.workers} workers:    {res['eval_naive_steps_per_s']:8.0f} env steps/s "
          f"(h={args.h}, d={args.d})")
    for name, ms in res["chunk_latency_ms_batch1"].items():
        print(f"chunk latency, batch 1, {name:12s} {ms:8.2f} ms")
    if args.json:
        atomic_write(args.json, json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
