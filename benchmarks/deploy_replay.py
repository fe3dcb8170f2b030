"""Real-time execution under real delay: `serve` + `robot` per (variant, method, injected
latency), beside the simulator replaying each cell's recorded delay traces on the same
placements (issue 29's measurement), in one command:

    # the delay-sensitive flow variant: the method_comparison / peers studies' seed-0 runs
    python benchmarks/deploy_replay.py --variant dyn=runs/mc/moving_ref/best_anneal_s0:4 \
        --methods naive,remac,ttrtc=ttrtc@runs/mc/moving_ref/ttrtc_s0,official=remac@runs/mc/moving_ref/official_s0,rtc,a2c2=a2c2@runs/mc/moving_ref/a2c2_s0 \
        --out benchmarks/results/deploy_dyn.json
    # the shipped flow transfer cube (`remac-ft fit recipe=flow_transfer_cube`, its ttrtc and a2c2
    # finetunes, and the official preset finetuned into runs/flow_transfer_cube_official)
    python benchmarks/deploy_replay.py --variant tc=runs/flow_transfer_cube:8 \
        --methods naive,remac,official=remac@runs/flow_transfer_cube_official,ttrtc,a2c2,rtc \
        --out benchmarks/results/deploy_tc.json
    python benchmarks/deploy_replay.py --variant dyn=runs/mc/moving_ref/best_anneal_s0:4 \
        --methods naive,rtc --latencies 0,0.075 --episodes 2 --episode-len 60 --work /tmp/dr   # a smoke run
    # pipelined robots (three queries in flight, chained prefixes), under their own labels
    python benchmarks/deploy_replay.py --variant dyn=runs/mc/moving_ref/best_anneal_s0:4 \
        --methods rtc_pipe=rtc --latencies 0.04 --robot inflight=3 --out benchmarks/results/deploy_pipe.json

Per variant (``NAME=RUN:H``; default the delay-sensitive flow variant at P = 8, h = 4 and the
shipped flow transfer cube at P = 16, h = 8), per method (a method the run has no policy
for, or that this checkout does not know yet, is listed as skipped; ``official`` is the
remac method served from ``<run>_official``, the same recipe finetuned with
``remac.preset=official``): one `remac-ft serve` process (torch 1 thread), then for each injected latency one `remac-ft robot` process
running ``--episodes`` episodes on `eval_seeds(0, N)` with the run's task, observations and
execution noise (the same noise stream the simulator draws for the same seed), its file
holding every query's delay trace. Then for each of those files `remac-ft eval
delay_model=replay trace=FILE` on the same seeds at the same h. Every step skips what is
already in ``--work``. The load average is recorded per cell; the measurement needs a quiet
machine (``--max-load``, default 1.5: a cell is refused on a busier one unless
``--allow-load``). The report prints, per cell, both successes with their 95 % intervals,
whether they overlap, the median measured delay, starved ticks and underestimates, then the
issue's acceptance checks.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from deploy_realtime import _cli, _env, _port, start_server, stop  # noqa: E402  (one server launcher)

DEFAULT_VARIANTS = ["dyn=runs/mc/moving_ref/best_anneal_s0:4", "tc=runs/flow_transfer_cube:8"]


def ms(lat: float) -> int:
    return int(round(lat * 1000))


def parse_variant(text: str) -> tuple[str, str, int]:
    try:
        name, rest = text.split("=", 1)
        ckpt, h = rest.rsplit(":", 1)
        return name, ckpt, int(h)
    except ValueError:
        raise SystemExit(f"--variant {text!r}: expected NAME=RUN_DIR:H, e.g. dyn=runs/mc/moving_ref/best_anneal_s0:4") from None


def run_task(ckpt: str) -> dict:
    """The run's task (name, obs, episode length; ``remac_ft.runs.load_run``'s reading) and the
    execution noise its recipe evaluates with."""
    from remac_ft.runs import load_run

    run = load_run(ckpt)
    task = dict(run.task)
    noise = float(((run.recipe or {}).get("eval") or {}).get("action_noise_std", 0.0) or 0.0)
    return {"name": task["name"], "obs": task["obs"], "episode_len": int(task.get("episode_len", 400)),
            "action_noise_std": noise}


def parse_method(text: str, run: str) -> tuple[str, str, str]:
    """``method`` or ``label=method@RUN`` ("{run}" in RUN: the variant's run directory) ->
    (label, method, run directory). ``official=remac@{run}_official``: the remac method served
    from the variant's run finetuned with remac.preset=official."""
    label, _, spec = text.partition("=") if "=" in text else (text, "", text)
    method, _, ckpt = spec.partition("@")
    return label, method, (ckpt.replace("{run}", run) if ckpt else run)


def has_policy(ckpt: str, method: str) -> str | None:
    """None when the run can serve ``method``, else why not. An A2C2 method (a2c2,
    remac+a2c2, ttrtc+a2c2) also needs its head, RUN/a2c2/<policy>."""
    from remac_ft.a2c2.store import head_dir, is_head_dir, train_hint
    from remac_ft.execution.strategies import A2C2_METHODS, STRATEGIES, strategy_policy

    if method not in STRATEGIES and method not in A2C2_METHODS:
        return f"method {method!r} is not in this checkout yet"
    role = strategy_policy(method)
    if not (Path(ckpt) / role / "config.json").exists():
        return f"{ckpt} has no {role} policy"
    if method in A2C2_METHODS and not is_head_dir(head_dir(ckpt, role)):
        return f"{ckpt} has no A2C2 head on its {role} policy ({train_hint(role, ckpt)})"
    return None


def served_method(method: str) -> tuple[str, list[str]]:
    """(the method `serve` runs, the extra `robot` keys): an A2C2 method's head runs in the robot's
    loop (remac_ft/a2c2/robot.py) on the chunks of the method it corrects, served as usual."""
    from remac_ft.execution.strategies import A2C2_METHODS

    if method in A2C2_METHODS:
        return A2C2_METHODS[method], [f"method={method}"]
    return method, []


# `serve` keys that change the method, and the eval key the replay sets to the same value
SERVE_EVAL_KEYS = {"vlash_from": "eval.vlash_from", "min_delay": "eval.min_delay", "num_steps": "sampling.num_steps"}


def serve_as_eval(serve: list[str]) -> list[str]:
    """The replay's overrides for the ``--serve`` keys (the simulator runs the method the server ran)."""
    out = []
    for kv in serve:
        key, _, value = kv.partition("=")
        if key not in SERVE_EVAL_KEYS:
            raise SystemExit(f"--serve {kv}: only {', '.join(SERVE_EVAL_KEYS)} are passed to serve (the replay "
                             f"must run the same method, so each needs its eval key)")
        out.append(f"{SERVE_EVAL_KEYS[key]}={value}")
    return out


def _load_ok(args) -> float:
    load = os.getloadavg()[0]
    if load > args.max_load and not args.allow_load:
        raise SystemExit(f"load average {load:.2f} > --max-load {args.max_load}: this measurement needs a quiet "
                         f"machine (nothing else running); pass --allow-load to measure anyway (it is recorded)")
    return load


def real(args, name: str, ckpt: str, h: int, task: dict, method: str, label: str) -> None:
    work = Path(args.work) / name
    work.mkdir(parents=True, exist_ok=True)
    todo = [lat for lat in args.lat if not (work / f"real_{label}_{ms(lat)}ms.json").exists()]
    if not todo:
        return
    port = _port()
    serves, robot_keys = served_method(method)
    if robot_keys:
        robot_keys.append(f"ckpt={ckpt}")
    proc, _ = start_server(ckpt, serves, port, work / f"serve_{label}.log", tuple(args.serve))
    try:
        for lat in todo:
            out = work / f"real_{label}_{ms(lat)}ms.json"
            cmd = _cli() + ["robot", f"server=127.0.0.1:{port}", f"task={task['name']}", f"obs={task['obs']}",
                            f"episodes={args.episodes}", f"episode_len={args.episode_len or task['episode_len']}",
                            f"h={h}", f"injected_latency={lat}", f"action_noise_std={task['action_noise_std']}",
                            "seed=0", f"out={out.with_suffix('.tmp.json')}", *robot_keys, *args.robot]
            load0 = _load_ok(args)
            print(f"[{name}] real {label} {ms(lat)} ms: " + " ".join(cmd[2:]), flush=True)
            t0 = time.time()
            with open(work / f"robot_{label}_{ms(lat)}ms.log", "w") as lf:
                rc = subprocess.call(cmd, stdout=lf, stderr=subprocess.STDOUT, env=_env())
            if rc != 0:
                raise RuntimeError(f"remac-ft robot exited {rc}; see {lf.name}")
            res = json.loads(out.with_suffix(".tmp.json").read_text())
            res["wall_s"], res["load_average"] = time.time() - t0, [load0, os.getloadavg()[0]]
            res["label"], res["ckpt"] = label, ckpt
            out.with_suffix(".tmp.json").unlink()
            out.write_text(json.dumps(res, indent=1))
    finally:
        stop(proc)


def replay(args, name: str, ckpt: str, h: int, task: dict, method: str, label: str) -> None:
    work = Path(args.work) / name
    for lat in args.lat:
        trace = work / f"real_{label}_{ms(lat)}ms.json"
        out = work / f"replay_{label}_{ms(lat)}ms"
        if not trace.exists() or (out / "results.json").exists():
            continue
        cmd = _cli() + ["eval", f"ckpt={ckpt}", f"methods={method}", "delay_model=replay", f"trace={trace}",
                        f"horizons={h}", f"episodes={args.episodes}", "seed=0", f"out={out}",
                        f"eval.action_noise_std={task['action_noise_std']}",
                        f"task.episode_len={args.episode_len or task['episode_len']}", "workers=0",
                        f"eval.num_envs={min(args.episodes, 10)}", *serve_as_eval(args.serve)]
        print(f"[{name}] replay {label} {ms(lat)} ms: " + " ".join(cmd[2:]), flush=True)
        with open(work / f"replay_{label}_{ms(lat)}ms.log", "w") as lf:
            rc = subprocess.call(cmd, stdout=lf, stderr=subprocess.STDOUT, env=_env())
        if rc != 0:
            raise RuntimeError(f"remac-ft eval exited {rc}; see {lf.name}")


def sign_test(b: int, c: int) -> float:
    """Two-sided exact sign test (McNemar's exact test) of b against c discordant pairs."""
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, k) for k in range(min(b, c) + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def paired(real_episodes: list[dict], replay_jsonl: Path) -> dict | None:
    """Episode by episode (the two paths share each seed's placement and execution noise; the
    policy's sampling noise differs): successes on the robot only and in the replay only, and
    the sign test's p. Two paths that differ only by chance give p ~ U(0, 1); the issue's check
    (the real rate inside the replay's 95 % interval) fails by chance in ~16 % of cells near
    p = 0.2 at 50 episodes, since both rates are noisy."""
    if not replay_jsonl.exists():
        return None
    sim = {}
    for line in replay_jsonl.read_text().splitlines():
        if line.strip():
            e = json.loads(line)
            sim[int(e["seed"])] = bool(e["success"])
    both = [(bool(e["success"]), sim[int(e["seed"])]) for e in real_episodes if int(e["seed"]) in sim]
    b = sum(r and not s for r, s in both)
    c = sum(s and not r for r, s in both)
    return {"pairs": len(both), "real_only": b, "replay_only": c, "p_sign": sign_test(b, c)}


def compare(a: Path, b: Path) -> str:
    """Two evaluations of one method on the same seeds (what-if replays): each one's success
    [95 % interval] and starved ticks, and episode by episode A only : B only with the sign test."""
    cells = []
    for d in (a, b):
        res = d / "results.json"
        if not res.exists() or not (d / "episodes.jsonl").exists():
            raise SystemExit(f"--compare: {d} is not a `remac-ft eval` output (needs results.json and episodes.jsonl)")
        found = json.loads(res.read_text())["cells"]
        if len(found) != 1:
            raise SystemExit(f"--compare: {d} has {len(found)} cells; compare evaluations of one method, d and h")
        cells.append(found[0])
    eps_a = [json.loads(line) for line in (a / "episodes.jsonl").read_text().splitlines() if line.strip()]
    pr = paired(eps_a, b / "episodes.jsonl")
    if not pr["pairs"]:
        raise SystemExit(f"--compare: {a} and {b} share no episode seeds")
    side = [f"{d.name}: {c['success_rate']:.2f} [{c['success_ci'][0]:.2f}, {c['success_ci'][1]:.2f}], "
            f"{c.get('starved', 0)} starved" for d, c in zip((a, b), cells)]
    return (f"{side[0]} | {side[1]} | paired over {pr['pairs']} episodes: "
            f"{pr['real_only']} : {pr['replay_only']} (p {pr['p_sign']:.2f})")


def rows_of(args, name: str, h: int) -> list[dict]:
    work, rows = Path(args.work) / name, []
    for f in sorted(work.glob("real_*ms.json")):
        res = json.loads(f.read_text())
        r, eps = dict(res["rows"][0]), res["episodes"]
        r["method"] = res.get("label", r["method"])  # e.g. "official": remac on the official-preset run
        med = lambda key: float(sorted(e[key] for e in eps)[len(eps) // 2]) if eps else None  # noqa: E731
        ds = [x for e in eps for x in e.get("measured_delays", [])]
        r.update(variant=f"{name}: serve+robot", latency_ms_p50=med("latency_ms_p50"),
                 d_range=[min(ds), max(ds)] if ds else None,
                 compute_ms_p50=med("compute_ms_p50"), wall_s=res.get("wall_s"),
                 load_average=res.get("load_average"), source=str(f),
                 # the robot's delay-estimate settings (no "rank": recorded before the predictive rank)
                 estimator=eps[0].get("estimator") if eps else None)
        rows.append(r)
        rep = work / f.name.replace("real_", "replay_").replace(".json", "") / "results.json"
        pair = paired(eps, rep.with_name("episodes.jsonl"))
        if pair is not None:
            r["paired_with_replay"] = pair
        if rep.exists():
            sim = json.loads(rep.read_text())
            (c,) = sim["cells"]
            lo, hi = c["success_ci"]
            rows.append({"task": sim["task"]["name"], "variant": f"{name}: simulator replaying the traces",
                         "policy": r["policy"], "method": r["method"], "d": c["delay"], "h": c["horizon"],
                         "injected_ms": r["injected_ms"], "success": c["success_rate"], "ci_low": lo, "ci_high": hi,
                         "episodes": c["episodes"], "seeds": sim["seeds"], "starved": c["starved"],
                         "underestimates": c["underestimates"], "queries": c["queries"], "source": str(rep)})
    return rows


def replay_of(rows: list[dict], r: dict) -> dict | None:
    """The replay row of the robot row ``r`` (same variant, method and injected latency)."""
    name = r["variant"].split(":")[0]
    return next((x for x in rows if x["variant"] == f"{name}: simulator replaying the traces"
                 and x["method"] == r["method"] and x["injected_ms"] == r["injected_ms"]), None)


def report(args, variants) -> dict:
    rows, checks, pooled = [], [], []
    print(f"{'variant':<8} {'method':<7} {'inj':>5} {'d med':>5} {'starved':>7} {'under':>9}  "
          f"{'serve+robot':<20} {'replayed traces':<20}")
    for name, _, h in variants:
        vrows = rows_of(args, name, h)
        rows += vrows
        real_rows = [r for r in vrows if r["variant"].endswith("serve+robot")]
        for r in real_rows:
            s = replay_of(vrows, r)
            overlap = s is not None and s["ci_low"] <= r["success"] <= s["ci_high"]
            sim_txt = "-" if s is None else f"{s['success']:.2f} [{s['ci_low']:.2f}, {s['ci_high']:.2f}]"
            pr = r.get("paired_with_replay")
            pair_txt = "" if pr is None else f"  paired {pr['real_only']}:{pr['replay_only']} p={pr['p_sign']:.2f}"
            print(f"{name:<8} {r['method']:<7} {r['injected_ms']:>3.0f}ms {r['d']!s:>5} {r['starved']:>7} "
                  f"{r['underestimates']:>4}/{r['queries']:<4}  {r['success']:.2f} [{r['ci_low']:.2f}, "
                  f"{r['ci_high']:.2f}]   {sim_txt}{'' if s is None else ('  inside' if overlap else '  OUTSIDE')}"
                  f"{pair_txt}")
            if s is not None:
                checks.append((f"{name} {r['method']} {r['injected_ms']:.0f} ms: real success inside the replay's "
                               "95 % interval", bool(overlap)))
            if r["injected_ms"] <= 40:
                checks.append((f"{name} {r['method']} {r['injected_ms']:.0f} ms: zero starved ticks", r["starved"] == 0))
            if r["queries"]:
                checks.append((f"{name} {r['method']} {r['injected_ms']:.0f} ms: underestimates < 5 % "
                               f"({r['underestimates']}/{r['queries']})", r["underestimates"] < 0.05 * r["queries"]))
        prs = [r["paired_with_replay"] for r in real_rows if r.get("paired_with_replay")]
        if prs:  # every cell's episodes together: does the robot win (or lose) more often than chance?
            b, c = sum(x["real_only"] for x in prs), sum(x["replay_only"] for x in prs)
            pooled.append({"variant": name, "cells": len(prs), "real_only": b, "replay_only": c,
                           "p_sign": sign_test(b, c)})
            print(f"{name}: over {len(prs)} cells, {b} episodes succeed on the robot only and {c} in the replay "
                  f"only (sign test p = {pooled[-1]['p_sign']:.3f})")
        at75 = {r["method"]: r["success"] for r in real_rows if r["injected_ms"] == 75}
        if name == "dyn" and "naive" in at75 and len(at75) > 1:
            best = max(v for m, v in at75.items() if m != "naive")
            checks.append((f"dyn 75 ms: best method {best:.2f} >= naive {at75['naive']:.2f} + 0.20",
                           best >= at75["naive"] + 0.20))
    for text, ok in checks:
        print(f"  [{'ok' if ok else 'NO'}] {text}")
    return {"rows": rows, "checks": [{"check": t, "ok": ok} for t, ok in checks], "paired": pooled}


def markdown(res: dict) -> str:
    """The results file's cells as docs/results/realtime.md's table (robot beside replay)."""
    rows = res["rows"]
    lines = ["| method | injected | d median (range) | latency p50 (compute) | starved robot / replay | under | "
             "serve + robot | replay of its traces | paired (p) |", "|---|---|---|---|---|---|---|---|---|"]
    ci = lambda r: f"{r['success']:.2f} [{r['ci_low']:.2f}, {r['ci_high']:.2f}]"  # noqa: E731
    real = [x for x in rows if x["variant"].endswith("serve+robot")]
    order = {m: i for i, m in enumerate(dict.fromkeys(x["method"] for x in real))}
    for r in sorted(real, key=lambda x: (x["variant"], order[x["method"]], x["injected_ms"])):
        s = replay_of(rows, r)
        pr = r.get("paired_with_replay")
        paired = "" if pr is None else f"{pr['real_only']} : {pr['replay_only']} ({pr['p_sign']:.2f})"
        under = f"{100 * r['underestimates'] / r['queries']:.1f} %" if r["queries"] else "-"
        rng = f" ({r['d_range'][0]}-{r['d_range'][1]})" if r.get("d_range") else ""
        lines.append(
            f"| {r['method']} | {r['injected_ms']:.0f} ms | {r['d']}{rng} | {r['latency_ms_p50']:.0f} ms "
            f"({r['compute_ms_p50']:.0f}) | {r['starved']} / {'-' if s is None else s['starved']} | {under} | "
            f"{ci(r)} | {'-' if s is None else ci(s)} | {paired} |")
    for p in res.get("paired", []):
        lines.append(f"\n{p['variant']}: over {p['cells']} cells, {p['real_only']} episodes succeed on the robot only "
                     f"and {p['replay_only']} in the replay only (sign test p = {p['p_sign']:.2f})")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", action="append", help="NAME=RUN_DIR:H (repeatable)")
    ap.add_argument("--methods", default="naive,rtc,ttrtc,remac,official=remac@{run}_official,a2c2",
                    help="METHOD or LABEL=METHOD@RUN ({run}: the variant's run directory)")
    ap.add_argument("--latencies", default="0,0.04,0.075,0.15")
    ap.add_argument("--robot", action="append", default=[], metavar="KEY=VALUE",
                    help="a `remac-ft robot` key for every cell of this run, e.g. inflight=3 (repeatable; give "
                         "the methods their own labels: cells are found by label in --work)")
    ap.add_argument("--serve", action="append", default=[], metavar="KEY=VALUE",
                    help="a `remac-ft serve` key for every method (vlash_from, num_steps; the replay sets the same)")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--episode-len", type=int, default=None, help="ticks per episode (default: the run's)")
    ap.add_argument("--work", default="runs/deploy_replay")
    ap.add_argument("--out", default=None, help="results file (rows in the project's row schema)")
    ap.add_argument("--max-load", type=float, default=1.5)
    ap.add_argument("--allow-load", action="store_true")
    ap.add_argument("--report-only", action="store_true")
    ap.add_argument("--markdown", metavar="FILE", help="print a results file (--out) as the docs' table and exit")
    ap.add_argument("--compare", nargs=2, metavar=("EVAL_A", "EVAL_B"),
                    help="two `remac-ft eval` outputs on the same seeds (e.g. one trace replayed with two "
                         "eval.replay_inflight): each one's success and starved ticks, and the paired sign test; exit")
    args = ap.parse_args()
    if args.markdown:
        print(markdown(json.loads(Path(args.markdown).read_text())))
        return
    if args.compare:
        print(compare(*map(Path, args.compare)))
        return
    args.lat = [float(v) for v in args.latencies.split(",") if v.strip()]
    variants = [parse_variant(v) for v in (args.variant or DEFAULT_VARIANTS)]
    skipped = []
    if not args.report_only:
        for name, ckpt, h in variants:
            task = run_task(ckpt)
            for spec in args.methods.split(","):
                label, m, run = parse_method(spec, ckpt)
                why = has_policy(run, m)
                if why:
                    skipped.append({"variant": name, "method": label, "reason": why})
                    print(f"[{name}] {label}: skipped ({why})", flush=True)
                    continue
                real(args, name, run, h, task, m, label)
                replay(args, name, run, h, task, m, label)
    res = report(args, variants)
    if args.out:
        res = {"command": "python benchmarks/deploy_replay.py " + " ".join(sys.argv[1:]),
               "load_average_at_report": os.getloadavg()[0], "skipped": skipped, **res}
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(args.out + ".tmp")
        tmp.write_text(json.dumps(res, indent=1))
        tmp.replace(args.out)
        print(f"-> {args.out}")


if __name__ == "__main__":
    main()
