"""What A2C2 and VLASH cost against the base (issue 28's cost table; a script, not a test).

    python benchmarks/peer_costs.py --out benchmarks/results/peer_costs.json
    python benchmarks/peer_costs.py --recipe flow_transfer_cube_dyn --rounds 20
    python benchmarks/peer_costs.py --only robot --out benchmarks/results/peer_costs_robot.json

For each method, at the recipe's sizes with fresh weights (latency does not depend on the
weights' values; a merged finetune has the base's architecture), one torch thread, batch 1,
interleaved rounds (``method_costs.interleaved``: every round times every method in a fresh
random order, medians of wall and thread-CPU time):

* ``per_chunk_ms``: one query as the harness makes it (``Strategy.propose``);
* ``per_tick_ms``: the work per executed action: 0 for a plain chunk (an index), the head's
  correction (normalization, MLP, unnormalization) for the A2C2 methods;
* ``params_added``: parameters beside the base at inference (the A2C2 head; a merged LoRA
  adds none) and ``params_trained`` (the head; the LoRA of a finetune);
* ``train_step_ms``: one training step (loss, backward, AdamW) at each method's batch size:
  the head at the paper's batch 512 (its policy chunks cached, as in training), VLASH and
  REMAC's LoRA step at the recipe's ``remac.train.batch_size``;
* ``robot`` (``--only robot``, or beside the rest): the head where it runs in deployment,
  `remac-ft robot method=a2c2` (``deploy.cli.run_robot``) against `remac-ft serve` of a fresh
  run with a fresh head (last layer drawn small, not zero, so the actions change) in this
  process over loopback, one episode of ``--robot-ticks`` on the recipe's simulator: the
  client's own per-tick record of the head call (``head_ms``), the extra observation read
  the head needs, and the loop's overruns with and without the head (same seed). The load
  average is recorded before and after: this box is shared.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from method_costs import batches, fresh_policy, interleaved, recipe_config  # noqa: E402

from remac_ft.a2c2.head import A2C2Head  # noqa: E402
from remac_ft.a2c2.runner import HeadRunner  # noqa: E402
from remac_ft.a2c2.train import A2C2Module  # noqa: E402
from remac_ft.execution.strategies import make_strategy  # noqa: E402
from remac_ft.policies.runner import PolicyRunner  # noqa: E402
from remac_ft.remac.lora import trainable_fraction  # noqa: E402
from remac_ft.remac.module import RemacModule  # noqa: E402
from remac_ft.vlash.train import VlashModule  # noqa: E402

METHODS = ("naive", "a2c2", "vlash", "remac", "remac+a2c2", "ttrtc", "ttrtc+a2c2")


def latency(cfg, rounds: int, h: int, d: int) -> dict:
    policy, stats = fresh_policy(cfg)
    runner = PolicyRunner(policy.eval(), stats)
    sm = policy.shape_meta
    head = HeadRunner(A2C2Head(sm.state_dim, sm.action_dim, policy.chunk_size, tuple(cfg.a2c2.hidden)), stats)
    rng = np.random.default_rng(0)
    obs = {"state": rng.standard_normal((1, sm.state_dim)).astype(np.float32)}
    prev = runner.predict(obs, None, 0, method="none")
    prefix = np.zeros_like(prev)
    prefix[:, : policy.chunk_size - h] = prev[:, h:]
    n = int(cfg.sampling.num_steps)
    roles = {"base": runner, "remac": runner, "ttrtc": runner, "vlash": runner}
    chunk, tick = {}, {}
    for m in METHODS:
        s = make_strategy(m, roles["base"], roles["remac"], ttrtc=roles["ttrtc"], vlash=roles["vlash"],
                          num_steps=n, init="noise", heads={"base": head, "remac": head, "ttrtc": head})
        s.reset(0)
        chunk[m] = (lambda s=s: s.propose(obs, prefix, np.array([d]), h))
        if hasattr(s, "correct"):
            tick[m] = (lambda s=s: s.correct(obs, prev[:, d], np.array([d])))
    with torch.no_grad():
        c, t = interleaved(chunk, rounds), interleaved(tick, rounds)
    return {m: {"per_chunk_ms": 1e3 * c[m][0], "per_chunk_cpu_ms": 1e3 * c[m][1],
                "per_tick_ms": 1e3 * t[m][0] if m in t else 0.0} for m in METHODS}


def training(cfg, rounds: int) -> dict:
    out = {}
    fns = {}
    # the head: chunks cached (the policy is frozen), batch 512 (the paper's)
    policy, stats = fresh_policy(cfg)
    sm = policy.shape_meta
    b = int(cfg.a2c2.train.batch_size)
    head = A2C2Head(sm.state_dim, sm.action_dim, policy.chunk_size, tuple(cfg.a2c2.hidden))
    mod = A2C2Module(head, policy, cfg.a2c2.train, 1000, num_steps=int(cfg.sampling.num_steps))
    hb = batches(policy, b, 1)[0]
    hb["states_along"] = torch.randn(b, policy.chunk_size, sm.state_dim)
    mod.policy_chunks(hb)  # warm the cache
    hopt = torch.optim.AdamW(head.parameters(), lr=1e-4)

    def head_step():
        hopt.zero_grad()
        mod.loss(hb).backward()
        hopt.step()

    fns["a2c2"] = head_step
    out["a2c2"] = {"params_trained": sum(p.numel() for p in head.parameters()),
                   "params_added": sum(p.numel() for p in head.parameters()), "batch": b}
    # VLASH: its LoRA finetune step
    vpol, vstats = fresh_policy(cfg)
    vmod = VlashModule(vpol.train(), cfg.remac, vstats, 1000)
    rb = int(cfg.remac.train.batch_size)
    vb = batches(vpol, rb, 1)[0]
    vb["actions_long"] = torch.randn(rb, int(cfg.remac.q_max) + vpol.chunk_size, vpol.action_dim)
    vb["is_pad_long"] = torch.zeros(rb, int(cfg.remac.q_max) + vpol.chunk_size, dtype=torch.bool)
    vopt = torch.optim.AdamW([p for p in vmod.peft.parameters() if p.requires_grad], lr=1e-4)

    def vlash_step():
        vopt.zero_grad()
        vmod.loss(vb).backward()
        vopt.step()

    fns["vlash"] = vlash_step
    out["vlash"] = {"params_trained": trainable_fraction(vmod.peft)[0], "params_added": 0, "batch": rb}
    # REMAC (the recipe's preset), for reference
    rpol, _ = fresh_policy(cfg)
    rmod = RemacModule(rpol.train(), cfg.remac, num_steps=int(cfg.sampling.num_steps),
                       total_steps=int(cfg.remac.train.max_steps), dataset_size=rb)
    rbatch = batches(rpol, rb, 1)[0]
    ropt = torch.optim.AdamW([p for p in rmod.peft.parameters() if p.requires_grad], lr=1e-4)

    def remac_step():
        ropt.zero_grad()
        rmod.compute_losses(rbatch)[0].backward()
        ropt.step()

    fns["remac"] = remac_step
    out["remac"] = {"params_trained": trainable_fraction(rmod.peft)[0], "params_added": 0, "batch": rb}
    res = interleaved(fns, rounds)
    for k, (w, c) in res.items():
        out[k].update(train_step_ms=1e3 * w, train_step_cpu_ms=1e3 * c)
    out["base_params"] = sum(p.numel() for p in policy.parameters())
    return out


def robot_side(cfg, ticks: int, workdir: Path) -> dict:
    """The head's per-tick cost in `remac-ft robot` (see the module docstring)."""
    import os
    import time

    from remac_ft.a2c2.store import head_dir, save_head
    from remac_ft.checkpoint import save_policy, weights_fingerprint
    from remac_ft.deploy.cli import ROBOT_KEYS, run_robot
    from remac_ft.deploy.server import PolicyServer, load_served
    from remac_ft.envs.aloha import AlohaEnv
    from remac_ft.execution.realtime import SimRobot
    from remac_ft.training.common import resolved

    load_before = os.getloadavg()
    policy, stats = fresh_policy(cfg)
    run = workdir / "run"
    save_policy(run / "base", policy, stats, resolved(cfg))
    sm = policy.shape_meta
    torch.manual_seed(1)
    head = A2C2Head(sm.state_dim, sm.action_dim, policy.chunk_size, tuple(cfg.a2c2.hidden))
    torch.nn.init.normal_(head.out.weight, 0.0, 0.01)
    save_head(head_dir(run, "base"), head, stats, "base", weights_fingerprint(policy.state_dict()), {})
    served = load_served(str(run), "naive")
    srv = PolicyServer(served, "127.0.0.1", 0, log=lambda m: None)
    rc = {k: d for k, (_, d) in ROBOT_KEYS.items()}
    rc.update(server=srv.address, task=str(cfg.task.name), obs=str(cfg.task.obs), episodes=1,
              episode_len=int(ticks))
    out = {}
    try:
        for name, extra in (("naive", {}), ("a2c2", {"method": "a2c2", "ckpt": str(run)})):
            res = run_robot({**rc, **extra, "out": str(workdir / f"robot_{name}.json")}, log=print)
            ep = res["episodes"][0]
            out[name] = {"ticks": int(ticks), "overruns": ep["overruns"],
                         "starved": ep["starved"], "latency_ms_p50": ep["latency_ms_p50"],
                         "compute_ms_p50": ep["compute_ms_p50"]}
            if "head_ms" in ep:
                ms = np.asarray(ep["head_ms"])
                out[name].update(head_ticks=len(ms), head_ms_p50=float(np.median(ms)),
                                 head_ms_p95=float(np.quantile(ms, 0.95)), head_ms_max=float(ms.max()),
                                 head_fallbacks=ep["head_fallbacks"])
    finally:
        srv.stop(None)
    env = AlohaEnv(str(cfg.task.name), str(cfg.task.obs))
    try:
        robot = SimRobot(env, 0)
        reads = []
        for _ in range(200):
            t0 = time.perf_counter()
            robot.get_observation()
            reads.append(time.perf_counter() - t0)
    finally:
        env.close()
    return {"episodes": out, "obs_read_ms_p50": 1e3 * float(np.median(reads)),
            "tick_ms": 1e3 * float(served.control_period_s),
            "loadavg_before": [round(v, 2) for v in load_before],
            "loadavg_after": [round(v, 2) for v in os.getloadavg()], "cpus": os.cpu_count()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--recipe", default="flow_transfer_cube_dyn")
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--h", type=int, default=4)
    ap.add_argument("--d", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--only", choices=("all", "robot"), default="all",
                    help="robot: only the head's per-tick cost in `remac-ft robot` (about half a minute)")
    ap.add_argument("--robot-ticks", type=int, default=400, help="ticks of the robot-side episode (0: skip it)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = recipe_config(args.recipe)
    robot = None
    if args.robot_ticks > 0:
        import tempfile

        with tempfile.TemporaryDirectory(prefix="peer_costs_") as tmp:
            robot = robot_side(cfg, args.robot_ticks, Path(tmp))
        a = robot["episodes"]["a2c2"]
        print(f"remac-ft robot, head per tick (client's record, {a['head_ticks']} ticks): p50 {a['head_ms_p50']:.3f} "
              f"ms p95 {a['head_ms_p95']:.3f} max {a['head_ms_max']:.3f}; observation read "
              f"{robot['obs_read_ms_p50']:.3f} ms; "
              f"overruns {robot['episodes']['naive']['overruns']} without the head, {a['overruns']} with; "
              f"load average {robot['loadavg_before']} -> {robot['loadavg_after']} on {robot['cpus']} CPUs")
    if args.only == "robot":
        res = {"command": " ".join(["python", "benchmarks/peer_costs.py", *(argv or sys.argv[1:])]),
               "recipe": args.recipe, "threads": 1, "batch": 1, "robot": robot}
        if args.out:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(res, indent=1))
        return 0
    lat = latency(cfg, args.rounds, args.h, args.d)
    tr = training(cfg, args.rounds)
    base = lat["naive"]["per_chunk_ms"]
    rows = []
    for m in METHODS:
        t = tr.get(m.split("+")[-1] if m.endswith("a2c2") else m, {})
        head = m.endswith("a2c2")
        rows.append({"method": m, **lat[m], "per_chunk_vs_base": lat[m]["per_chunk_ms"] / base,
                     "params_added": tr["a2c2"]["params_added"] if head else 0,
                     "train_step_ms": t.get("train_step_ms") if m in ("a2c2", "vlash", "remac") else None})
    res = {"command": " ".join(["python", "benchmarks/peer_costs.py", *(argv or sys.argv[1:])]),
           "recipe": args.recipe, "h": args.h, "d": args.d, "threads": 1, "batch": 1,
           "rows": rows, "training": tr, "robot": robot}
    print(f"{'method':12s} {'chunk ms':>9s} {'x base':>7s} {'tick ms':>8s} {'added':>8s} {'train step ms':>14s}")
    for r in rows:
        ts = "-" if r["train_step_ms"] is None else f"{r['train_step_ms']:.1f}"
        print(f"{r['method']:12s} {r['per_chunk_ms']:9.2f} {r['per_chunk_vs_base']:7.2f} {r['per_tick_ms']:8.3f} "
              f"{r['params_added']:8d} {ts:>14s}")
    print(f"base parameters {tr['base_params']}; trained: head {tr['a2c2']['params_trained']} (batch "
          f"{tr['a2c2']['batch']}), VLASH LoRA {tr['vlash']['params_trained']}, REMAC LoRA {tr['remac']['params_trained']}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
