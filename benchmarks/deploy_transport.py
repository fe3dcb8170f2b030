"""Transport overhead of `remac-ft serve` on loopback, against an in-process call.

    python benchmarks/deploy_transport.py --out benchmarks/results/deploy_transport.json

A server process serves ``ClockPolicy`` (a near-free policy, so the figure is the
transport) with the flow recipe's shapes: P = 16, 14-dim actions, a 35-dim state (and,
in a second row, one 120x160 camera image). The client sends ``--n`` chunk requests
carrying the state and a full 16 x 14 float32 prefix, one at a time, and records the
round trip and the server's reported compute time; overhead = round trip - compute.
The in-process row is the same strategy's ``propose`` called directly, minus the same
policy compute (so it is the cost of the numpy/torch conversions the server also pays).
Figures are p50 / p99 in milliseconds; nothing here is a pass/fail test (goal: p50 < 2 ms).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

P, D, S = 16, 14, 35


def _served(pixels: bool):
    from remac_ft.checkpoint import weights_fingerprint
    from remac_ft.deploy.server import ServedPolicy
    from remac_ft.execution.strategies import make_strategy
    from remac_ft.execution.toy import ClockPolicy, identity_stats
    from remac_ft.policies.runner import PolicyRunner

    pol = ClockPolicy(P, state_dim=S, action_dim=D)
    if pixels:
        pol.shape_meta.cameras, pol.shape_meta.image_size = ("top",), (120, 160)
    runner = PolicyRunner(pol, identity_stats(S, D))
    strat = make_strategy("remac", runner, runner)
    cams = ("top",) if pixels else ()
    # the clock's actions are 100 t in normalized units: the output bound is widened (not
    # switched off) so the server still pays for the full check of every chunk
    return ServedPolicy(strat, "bench:state(35)", 0.02, weights_fingerprint(pol.state_dict()), cams,
                        (120, 160) if pixels else (), max_action_z=1e7)


def child(port: int, pixels: bool) -> None:
    import torch

    from remac_ft.deploy.server import PolicyServer

    torch.set_num_threads(1)
    srv = PolicyServer(_served(pixels), "127.0.0.1", port, log=lambda m: None)
    print(srv.port, flush=True)
    srv.wait()


def pct(xs) -> dict:
    a = 1e3 * np.asarray(xs)
    return {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
            "mean_ms": float(a.mean())}


def bench(n: int, pixels: bool) -> dict:
    from remac_ft.deploy import policy_pb2 as pb
    from remac_ft.deploy.client import RobotClient

    proc = subprocess.Popen([sys.executable, __file__, "--child", "0"] + (["--pixels"] if pixels else []),
                            stdout=subprocess.PIPE, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        port = int(proc.stdout.readline())
        spec = pb.RobotSpec(action_dim=D, state_dim=S, state_layout="bench:state(35)", control_period_s=0.02,
                            cameras=["top"] if pixels else [], image_size=[120, 160] if pixels else [])
        c = RobotClient(f"127.0.0.1:{port}", spec)
        c.connect()
        rng = np.random.default_rng(0)
        obs = {"state": rng.standard_normal(S).astype(np.float32)}
        if pixels:
            obs["images"] = rng.integers(0, 255, (1, 120, 160, 3), dtype=np.uint8)
        prefix = rng.standard_normal((P, D)).astype(np.float32)
        rtt, comp, size = [], [], 0
        for i in range(n + 50):
            obs["state"][0] = i
            req = c._request(i, obs, prefix, 8, 4, 8)
            size = req.ByteSize()
            t0 = time.perf_counter()
            reply = c.stub.Predict(req, timeout=5)
            arr = np.frombuffer(reply.chunk.data, dtype=np.float32).reshape(P, D)
            dt = time.perf_counter() - t0
            assert arr[0, 0] == 100 * i
            if i >= 50:
                rtt.append(dt)
                comp.append(reply.compute_s)
        c.close()
    finally:
        proc.kill()
        proc.wait()
    over = np.asarray(rtt) - np.asarray(comp)
    return {"request_bytes": size, "round_trip": pct(rtt), "server_compute": pct(comp), "overhead": pct(over)}


def in_process(n: int) -> dict:
    srv = _served(False)
    s = srv.strategy
    s.reset(0)
    rng = np.random.default_rng(0)
    obs = {"state": rng.standard_normal((1, S)).astype(np.float32)}
    prefix = rng.standard_normal((1, P, D)).astype(np.float32)
    ts = []
    for i in range(n + 50):
        t0 = time.perf_counter()
        s.propose(obs, prefix, np.array([4]), 8)
        if i >= 50:
            ts.append(time.perf_counter() - t0)
    return {"call": pct(ts)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--pixels", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        return child(args.child, args.pixels)
    import torch

    torch.set_num_threads(1)
    t0 = time.time()
    res = {"command": "python benchmarks/deploy_transport.py" + (f" --n {args.n}" if args.n != 2000 else "")
           + (f" --out {args.out}" if args.out else ""),
           "machine": f"{platform.node()} {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start",
           "n": args.n, "shapes": {"chunk": [P, D], "prefix": [P, D], "state": [S]},
           "loopback_state": bench(args.n, False), "loopback_state_image": bench(args.n, True),
           "in_process": in_process(args.n)}
    res["wall_s"] = time.time() - t0
    res["load_average_end"] = os.getloadavg()[0]
    for k in ("loopback_state", "loopback_state_image"):
        r = res[k]
        print(f"{k:<22} {r['request_bytes']:>6} B request: round trip p50 {r['round_trip']['p50_ms']:.3f} / p99 "
              f"{r['round_trip']['p99_ms']:.3f} ms, server compute p50 {r['server_compute']['p50_ms']:.3f} ms, "
              f"transport overhead p50 {r['overhead']['p50_ms']:.3f} / p99 {r['overhead']['p99_ms']:.3f} ms")
    c = res["in_process"]["call"]
    print(f"{'in_process':<22} propose() p50 {c['p50_ms']:.3f} / p99 {c['p99_ms']:.3f} ms "
          f"(the server's compute_s measures this same call)")
    print(f"wall {res['wall_s']:.0f} s; {res['machine']}; load average at end {res['load_average_end']:.1f}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(str(args.out) + ".tmp")
        tmp.write_text(json.dumps(res, indent=1))
        tmp.replace(args.out)


if __name__ == "__main__":
    main()
