"""Success through `remac-ft serve` + `remac-ft robot` on wall-clock time, beside the
simulated executor at the delays those latencies measure to, and what a killed server costs.

    python benchmarks/deploy_realtime.py real --ckpt RUN [--methods naive,rtc,remac] [--latencies 0,0.075,0.15]
    python benchmarks/deploy_realtime.py sim  --ckpt RUN     # remac-ft eval at the measured delays
    python benchmarks/deploy_realtime.py kill --ckpt RUN     # SIGKILL the server mid-episode, restart it
    python benchmarks/deploy_realtime.py report --out benchmarks/results/deploy_flow_tc.json

``real``: one `remac-ft serve` process per method (torch 1 thread), and for each injected
latency one `remac-ft robot` process running ``--episodes`` episodes on the evaluation
seeds of seed 0 (the same seeds `remac-ft eval seed=0` uses) at h = ``--h``.
``sim``: for each method, `remac-ft eval` with delay_model=window_max (true delay jitters
+-1 around d, estimate = window max of measured delays: the real path's estimator) at the
median delay each latency measured to, where that d is valid for the simulator
(d <= min(h, P - h)). ``kill``: ``--kill-episodes`` episodes where the server is killed
with SIGKILL at tick ``--kill-tick`` and restarted at once; reports ticks held, the
seconds from the kill to the next chunk in use, and from the restarted server's
"listening" line to that chunk (the client's own reconnect cost).
Every step skips what is already in ``--work`` (move a cell to ``--work``/earlier/ or
/overlapped/ to measure it again: ``report`` keeps those in the file, marked); everything is wall-clock, so the load on
the machine shows in the compute latency (recorded in each file).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
P_DEFAULT = 16


def _env() -> dict:
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cli() -> list[str]:
    return [sys.executable, "-m", "remac_ft.cli"]


def start_server(ckpt: str, method: str, port: int, log_path: Path, extra: tuple = ()) -> tuple[subprocess.Popen, float]:
    """Start `remac-ft serve` (``extra``: more serve keys); returns (process, time.time() of its
    "listening" line)."""
    f = open(log_path, "a")
    proc = subprocess.Popen(_cli() + ["serve", f"ckpt={ckpt}", f"method={method}", f"port={port}", *extra],
                            stdout=subprocess.PIPE, stderr=f, text=True, env=_env())
    deadline = time.time() + 180
    while time.time() < deadline:
        line = proc.stdout.readline()
        if not line:
            raise RuntimeError(f"remac-ft serve {method} exited ({proc.wait()}); see {log_path}")
        f.write(line)
        f.flush()
        if "listening on" in line:
            threading.Thread(target=lambda: [f.write(x) for x in proc.stdout], daemon=True).start()
            return proc, time.time()
    proc.kill()
    raise RuntimeError(f"remac-ft serve {method} did not start within 180 s")


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def has_policy(ckpt: str, method: str) -> bool:
    from remac_ft.execution.strategies import strategy_policy

    role = strategy_policy(method)
    p = Path(ckpt)
    return (p / ("remac" if role == "remac" else "base") / "config.json").exists()


def real(args) -> None:
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    for m in args.methods.split(","):
        todo = [lat for lat in map(float, args.latencies.split(","))
                if not (work / f"real_{m}_{int(round(lat * 1000))}ms.json").exists()]
        if not todo:
            print(f"real {m}: done")
            continue
        if not has_policy(args.ckpt, m):
            print(f"real {m}: skipped, {args.ckpt} has no policy for it yet")
            continue
        port = _port()
        proc, _ = start_server(args.ckpt, m, port, work / f"serve_{m}.log")
        try:
            for lat in todo:
                out = work / f"real_{m}_{int(round(lat * 1000))}ms.json"
                cmd = _cli() + ["robot", f"server=127.0.0.1:{port}", "task=transfer_cube",
                                f"episodes={args.episodes}", f"h={args.h}", f"injected_latency={lat}",
                                "seed=0", f"out={out}"]
                print(f"real {m} injected {lat * 1000:.0f} ms: " + " ".join(cmd[2:]), flush=True)
                t0 = time.time()
                load0 = os.getloadavg()[0]
                with open(work / f"robot_{m}_{int(round(lat * 1000))}ms.log", "w") as lf:
                    rc = subprocess.call(cmd, stdout=lf, stderr=subprocess.STDOUT, env=_env())
                if rc != 0:
                    raise RuntimeError(f"remac-ft robot exited {rc}; see {lf.name}")
                res = json.loads(out.read_text())
                res["wall_s"], res["load_average"] = time.time() - t0, [load0, os.getloadavg()[0]]
                out.write_text(json.dumps(res, indent=1))
                r = res["rows"][0]
                print(f"  success {r['success']:.2f} [{r['ci_low']:.2f}, {r['ci_high']:.2f}] median d {r['d']} "
                      f"(mean {r['d_mean']:.2f}) starved {r['starved']} late {r['late']} overruns {r['overruns']} "
                      f"wall {res['wall_s']:.0f} s", flush=True)
        finally:
            stop(proc)


def sim(args) -> None:
    work = Path(args.work)
    for m in args.methods.split(","):
        reals = sorted(work.glob(f"real_{m}_*ms.json"))
        ds = sorted({json.loads(f.read_text())["rows"][0]["d"] for f in reals})
        ok = [d for d in ds if d is not None and d <= min(args.h, P_DEFAULT - args.h)]
        if not ok:
            print(f"sim {m}: no measured delay valid for the simulator ({ds})")
            continue
        out = work / f"sim_{m}"
        if (out / "results.json").exists() and set(json.loads((out / "results.json").read_text())["delays"]) >= set(ok):
            print(f"sim {m}: done")
            continue
        cmd = _cli() + ["eval", f"ckpt={args.ckpt}", f"methods={m}", "delays=" + ",".join(map(str, ok)),
                        f"horizons={args.h}", f"episodes={args.episodes}", "seed=0", "delay_model=window_max",
                        f"out={out}"]
        print("sim: " + " ".join(cmd[2:]), flush=True)
        t0 = time.time()
        with open(work / f"sim_{m}.log", "w") as lf:
            rc = subprocess.call(cmd, stdout=lf, stderr=subprocess.STDOUT, env=_env())
        if rc != 0:
            raise RuntimeError(f"remac-ft eval exited {rc}; see {lf.name}")
        print(f"  wall {time.time() - t0:.0f} s", flush=True)


def kill(args) -> None:
    import numpy as np

    from remac_ft.deploy.client import RobotClient, robot_spec
    from remac_ft.envs.aloha import AlohaEnv
    from remac_ft.execution.realtime import SimRobot
    from remac_ft.seeds import eval_seeds

    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    out = work / f"kill_{args.kill_method}.json"
    if out.exists():
        print("kill: done")
        return
    port = _port()
    env = AlohaEnv("transfer_cube")
    rows = []
    proc, _ = start_server(args.ckpt, args.kill_method, port, work / "serve_kill.log")
    try:
        for seed in eval_seeds(0, args.kill_episodes):
            c = RobotClient(f"127.0.0.1:{port}", robot_spec("transfer_cube"), horizon=args.h, connect_timeout_s=180)
            robot = SimRobot(env, seed)
            box = {}
            th = threading.Thread(target=lambda: box.setdefault("log", c.run(robot, 400 + 3000, seed=seed)))
            th.start()
            while c.log is None or len(c.log.actions) < args.kill_tick:
                time.sleep(0.005)
            t_kill = time.time()
            proc.kill()
            proc.wait()
            proc, t_ready = start_server(args.ckpt, args.kill_method, port, work / "serve_kill.log")
            while th.is_alive() and not (c.log.faults and len(c.log.queries) and
                                         c.log.queries[-1]["used"] >= c.log.faults[-1]["start_tick"]):
                time.sleep(0.01)
            # the episode goes on to 400 ticks of task time after the kill's outage is over
            f_start = time.time()
            while th.is_alive() and time.time() - f_start < 0.02 * 400:
                time.sleep(0.05)
            th.join(30)
            log = box["log"]
            c.close()
            f = log.faults[0] if log.faults else {}
            t_used = f.get("end_wall")  # wall time the first chunk after the outage was used
            row = {"seed": seed, "kill_tick": args.kill_tick, "fault": f, "ticks_held": f.get("ticks_held"),
                   "kill_to_chunk_s": None if t_used is None else t_used - t_kill,
                   "restart_s": t_ready - t_kill,
                   "ready_to_chunk_s": None if t_used is None else t_used - t_ready,
                   "success": bool(robot.success), "ticks": len(log.actions), "starved": log.starved}
            rows.append(row)
            print(f"kill seed {seed}: held {row['ticks_held']} ticks, kill -> chunk {row['kill_to_chunk_s']:.2f} s "
                  f"(server restart {row['restart_s']:.2f} s, ready -> chunk {row['ready_to_chunk_s']:.2f} s), "
                  f"success {row['success']}", flush=True)
    finally:
        stop(proc)
        env.close()
    res = {"method": args.kill_method, "h": args.h, "episodes": rows,
           "ticks_held_mean": float(np.mean([r["ticks_held"] for r in rows])),
           "ready_to_chunk_s_mean": float(np.mean([r["ready_to_chunk_s"] for r in rows])),
           "load_average": os.getloadavg()[0]}
    out.write_text(json.dumps(res, indent=1))


def report(args) -> None:
    work = Path(args.work)
    rows, real_cells, sims = [], [], {}
    # earlier/: cells measured again (heavier contention then); overlapped/: cells that ran beside
    # this session's own tests. Both are kept in the results file, marked, and left out of the table.
    tags = {work: "", work / "earlier": " (earlier, heavier contention)",
            work / "overlapped": " (overlapped with other runs of ours)"}
    for folder, tag in tags.items():
        for f in sorted(folder.glob("real_*ms.json")):
            res = json.loads(f.read_text())
            r = dict(res["rows"][0])
            eps = res["episodes"]
            r.update(variant=f"serve+robot, injected {r['injected_latency_s'] * 1000:.0f} ms{tag}",
                     latency_ms_p50=float(sorted(e["latency_ms_p50"] for e in eps)[len(eps) // 2]),
                     compute_ms_p50=float(sorted(e["compute_ms_p50"] for e in eps)[len(eps) // 2]),
                     wall_s=res.get("wall_s"), load_average=res.get("load_average"), source=str(f))
            rows.append(r)
            if not tag:
                real_cells.append(r)
    for d in sorted(work.glob("earlier/sim_*/results.json")):
        res = json.loads(d.read_text())
        for c in res["cells"]:
            lo, hi = c["success_ci"]
            rows.append({"task": res["task"]["name"], "variant": "simulated executor (window_max), for an earlier cell",
                         "policy": res["policies"]["remac" if c["method"].startswith("remac") else "base"],
                         "method": c["method"], "d": c["delay"], "h": c["horizon"], "success": c["success_rate"],
                         "ci_low": lo, "ci_high": hi, "episodes": c["episodes"], "seeds": res["seeds"],
                         "mean_true_delay": c["mean_true_delay"], "source": str(d)})
    for d in sorted(work.glob("sim_*/results.json")):
        res = json.loads(d.read_text())
        for c in res["cells"]:
            lo, hi = c["success_ci"]
            row = {"task": res["task"]["name"], "variant": "simulated executor (window_max)",
                   "policy": res["policies"]["remac" if c["method"].startswith("remac") else "base"],
                   "method": c["method"], "d": c["delay"], "h": c["horizon"], "success": c["success_rate"],
                   "ci_low": lo, "ci_high": hi, "episodes": c["episodes"], "seeds": res["seeds"],
                   "mean_true_delay": c["mean_true_delay"], "source": str(d)}
            rows.append(row)
            sims[(c["method"], c["delay"])] = row
    order = {m: i for i, m in enumerate(args.methods.split(","))}
    real_cells.sort(key=lambda r: (order.get(r["method"], 99), r["injected_latency_s"]))
    kills = [json.loads(f.read_text()) for f in sorted(work.glob("kill_*.json"))]
    print(f"{'method':<7} {'injected':>8} {'d med':>5} {'d mean':>6} {'lat p50':>8} {'comp p50':>8} "
          f"{'starved':>7} {'late':>4}  serve+robot          simulated (window_max, same d)")
    for r in real_cells:
        s = sims.get((r["method"], r["d"]))
        sim_txt = "-" if s is None else f"{s['success']:.2f} [{s['ci_low']:.2f}, {s['ci_high']:.2f}]"
        agree = "" if s is None else ("  overlap" if r["ci_low"] <= s["ci_high"] and s["ci_low"] <= r["ci_high"]
                                      else "  DISJOINT")
        print(f"{r['method']:<7} {r['injected_latency_s'] * 1000:>6.0f}ms {r['d']:>5} {r['d_mean']:>6.2f} "
              f"{r['latency_ms_p50']:>6.0f}ms {r['compute_ms_p50']:>6.0f}ms {r['starved']:>7} {r['late']:>4}  "
              f"{r['success']:.2f} [{r['ci_low']:.2f}, {r['ci_high']:.2f}]   {sim_txt}{agree}")
    for k in kills:
        print(f"killed server ({k['method']}): ticks held mean {k['ticks_held_mean']:.0f}, restarted server "
              f"ready -> chunk in use {k['ready_to_chunk_s_mean']:.2f} s; per episode: " +
              "; ".join(f"held {e['ticks_held']}, kill->chunk {e['kill_to_chunk_s']:.1f} s, success {e['success']}"
                        for e in k["episodes"]))
    if args.out:
        res = {"command": " && ".join([
            f"python benchmarks/deploy_realtime.py {step} --ckpt {args.ckpt} --work {args.work} --episodes "
            f"{args.episodes} --h {args.h}" for step in ("real", "sim", "kill")] +
            [f"python benchmarks/deploy_realtime.py report --work {args.work} --out {args.out}"]),
               "rows": rows, "kill": kills}
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(str(args.out) + ".tmp")
        tmp.write_text(json.dumps(res, indent=1))
        tmp.replace(args.out)
        print(f"-> {args.out}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("step", choices=["real", "sim", "kill", "report"])
    ap.add_argument("--ckpt", default="runs/flow_transfer_cube")
    ap.add_argument("--methods", default="naive,rtc,remac")
    ap.add_argument("--latencies", default="0,0.075,0.15")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--h", type=int, default=8)
    ap.add_argument("--work", default="runs/deploy_study")
    ap.add_argument("--kill-method", default="naive")
    ap.add_argument("--kill-episodes", type=int, default=3)
    ap.add_argument("--kill-tick", type=int, default=100)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    {"real": real, "sim": sim, "kill": kill, "report": report}[args.step](args)


if __name__ == "__main__":
    main()
