"""What the hardening of `remac-ft serve` (issue 30) costs and how fast it frees a slot.

    python benchmarks/serve_hardening.py --out benchmarks/results/serve_hardening.json

In-process loopback server (``ClockPolicy``, the flow recipe's shapes: 35-dim state,
P = 16 x 14 chunk and prefix, token set). Three figures, none a pass/fail test:

* the value checks per request (``guard.Bounds``: state, prefix rows, chunk), timed alone;
* a 15 MiB garbage body: time to UNAUTHENTICATED without the token (no handler reads or
  parses it) against INVALID_ARGUMENT with it (received and parsed, then refused); and the
  time to UNAUTHENTICATED for 10 B, 1 MiB, 15 MiB and 60 MiB (over the 16 MiB limit) bodies;
* 20 robots that handshake and vanish without Bye (4 slots): seconds until a new robot's
  handshake is accepted (retrying every 0.1 s), at the default ``session_idle_s``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import grpc
import numpy as np

P, D, S = 16, 14, 35
TOKEN = "bench-token"


def _server():
    from remac_ft.checkpoint import weights_fingerprint
    from remac_ft.deploy.server import PolicyServer, ServedPolicy
    from remac_ft.execution.strategies import make_strategy
    from remac_ft.execution.toy import ClockPolicy, identity_stats
    from remac_ft.policies.runner import PolicyRunner

    pol = ClockPolicy(P, state_dim=S, action_dim=D, clock=0.0)
    runner = PolicyRunner(pol, identity_stats(S, D))
    sp = ServedPolicy(make_strategy("remac", runner, runner), "bench:state(35)", 0.02,
                      weights_fingerprint(pol.state_dict()))
    return PolicyServer(sp, "127.0.0.1", 0, token=TOKEN, log=lambda m: None)


def checks(n: int) -> dict:
    from remac_ft.deploy.guard import Bounds
    from remac_ft.execution.toy import identity_stats

    b = Bounds(identity_stats(S, D))
    rng = np.random.default_rng(0)
    state, prefix, chunk = (rng.standard_normal(s).astype(np.float32) for s in ((S,), (P, D), (P, D)))
    t0 = time.perf_counter()
    for _ in range(n):
        b.check_input("state", state)
        b.check_input("prefix", prefix[:8], kind="action")
        assert b.chunk_problem(chunk) is None
    return {"per_request_us": 1e6 * (time.perf_counter() - t0) / n, "n": n}


def garbage(server) -> dict:
    ch = grpc.insecure_channel(server.address, options=[("grpc.max_send_message_length", 64 << 20)])
    raw = ch.unary_unary("/remac_ft.deploy.v1.PolicyService/Predict")
    body = b"\xff" * (15 << 20)
    out = {}
    for name, meta, want in (("no_token", (), grpc.StatusCode.UNAUTHENTICATED),
                             ("with_token", (("x-remac-token", TOKEN),), grpc.StatusCode.INVALID_ARGUMENT)):
        ts = []
        for _ in range(5):
            t0 = time.perf_counter()
            try:
                raw(body, timeout=30, metadata=meta)
            except grpc.RpcError as ex:
                assert ex.code() == want, (ex.code(), ex.details())
            ts.append(time.perf_counter() - t0)
        out[name] = {"median_ms": 1e3 * float(np.median(ts)), "status": want.name}
    out["no_token_by_size"] = {}
    for size in (10, 1 << 20, 15 << 20, 60 << 20):
        ts, body = [], b"\xff" * size
        for _ in range(5):
            t0 = time.perf_counter()
            try:
                raw(body, timeout=30)
            except grpc.RpcError as ex:
                assert ex.code() == grpc.StatusCode.UNAUTHENTICATED, (size, ex.code())
            ts.append(time.perf_counter() - t0)
        out["no_token_by_size"][str(size)] = 1e3 * float(np.median(ts))
    ch.close()
    return out


def vanish(server, n: int = 20) -> dict:
    from remac_ft.deploy import policy_pb2 as pb
    from remac_ft.deploy.client import Refused, RobotClient

    spec = pb.RobotSpec(action_dim=D, state_dim=S, state_layout="bench:state(35)", control_period_s=0.02)
    accepted = 0
    for _ in range(n):
        c = RobotClient(server.address, spec, token=TOKEN)
        try:
            c.connect(timeout_s=5)
            accepted += 1
        except Refused:
            pass
        c.channel.close()  # no Bye
    t0, c, tries = time.perf_counter(), RobotClient(server.address, spec, token=TOKEN), 0
    while True:
        tries += 1
        try:
            c.connect(timeout_s=5)
            break
        except Refused:
            time.sleep(0.1)
    waited = time.perf_counter() - t0
    c.close()
    return {"vanished": n, "accepted_of_them": accepted, "new_robot_served_after_s": waited, "tries": tries,
            "session_idle_s": server.servicer.sessions.idle_s}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    srv = _server()
    try:
        res = {"command": "python benchmarks/serve_hardening.py" + (f" --out {args.out}" if args.out else ""),
               "load_average_start": os.getloadavg()[0], "checks": checks(5000), "garbage_15MiB": garbage(srv),
               "vanished_robots": vanish(srv), "load_average_end": os.getloadavg()[0]}
    finally:
        srv.stop(None)
    print(json.dumps(res, indent=1))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
