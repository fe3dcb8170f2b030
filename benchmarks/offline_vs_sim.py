"""Does ``remac-ft score`` rank methods as the simulator does? (issue 31, last item)

A robot without a simulator can only be judged offline, on its held-out recordings; that is
worth something only if lower offline error goes with higher closed-loop success. This pairs
every simulator cell already evaluated for a run (RUN/**/results.json: run, method, d, h,
success, eval seed, episodes; cells of one policy on several seed ranges are pooled) with the
offline score of the same run, method, d and h (``remac-ft score``, run here in-process and
reused when its results.json already holds those cells), then reports Spearman's rho between
simulator success and each offline metric (l1, l1_exec, jump) per task and pooled over tasks
(the n-weighted mean of the per-task rho), and, for the method comparison proper, the share
of same-(task, d, h) cell pairs the offline metric orders like the simulator. Sign: rho < 0
means agreement (lower error, higher success); ``agree = -rho`` is printed. p-values are
permutations of success within each task (or each (task, d, h) group); CIs are bootstraps
of cells within each task. numpy only.

    python benchmarks/offline_vs_sim.py                          # every run under /work/main/runs
    python benchmarks/offline_vs_sim.py /work/main/runs/act_transfer_cube --score-root runs/offline_vs_sim

Rerun it as more simulator cells land: scores already written are reused.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

METRICS = ("l1", "l1_exec", "jump")
ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- simulator cells

def _is_sim_results(res: dict) -> bool:
    cells = res.get("cells") or []
    return "held_out" not in res and bool(cells) and all("success_rate" in c for c in cells)


def sim_cells(run_dir: Path) -> list[dict]:
    """Every fixed-delay simulator cell under ``run_dir`` (one row per results.json cell)."""
    run_dir, rows = Path(run_dir), []
    for f in sorted(Path(run_dir).rglob("results.json")):
        try:
            res = json.loads(f.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if not _is_sim_results(res):
            continue
        ck = Path(str(res.get("ckpt") or run_dir))
        if run_dir.name not in (ck.name, ck.parent.name):
            continue  # a copy of another run's evaluation (e.g. RUN_s11 holding RUN's eval)
        cfg = res.get("config", {})
        if cfg.get("delay_model", "fixed") != "fixed" or cfg.get("trace") or cfg.get("displace_prob", 0):
            continue  # the offline protocol is a fixed delay, no disturbance
        seeds = res.get("seeds") or {}
        for c in res["cells"]:
            rows.append({"run": str(run_dir), "task": (res.get("task") or {}).get("name", "?"),
                         "method": c["method"], "d": int(c["delay"]), "h": int(c["horizon"]),
                         "successes": int(c["successes"]), "episodes": int(c["episodes"]),
                         "eval_seed": cfg.get("seed"), "first_seed": seeds.get("first"),
                         "source": str(f.relative_to(run_dir).parent),
                         "sampler": {"num_steps": cfg.get("num_steps"), "init": cfg.get("init"),
                                     "te_m": cfg.get("te_m"), "rtc_beta": cfg.get("rtc_beta"),
                                     "bid_samples": cfg.get("bid_samples"), "bid_rho": cfg.get("bid_rho")}})
    return rows


def policy_fingerprint(run_dir: Path, method: str) -> str:
    """md5 of the weights ``method`` runs on (base/, plus remac/ or ttrtc/ for those methods, plus
    the A2C2 head a2c2/<role>/ for the head's methods), so a run that holds a bit-identical copy
    of another's finetune counts once, and two heads on one base are two policies."""
    from remac_ft.execution.strategies import strategy_policy

    role = strategy_policy(method)
    h = hashlib.md5(role.encode())
    heads = [f"a2c2/{role}"] if "a2c2" in method else []
    for sub in ["base"] + ([role] if role != "base" else []) + heads:
        d = Path(run_dir) / sub
        for f in sorted(d.rglob("*.safetensors")) if d.is_dir() else []:
            h.update(str(f.relative_to(d)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def sampler_key(sampler: dict) -> str:
    """The sampler settings as one string: one run's cells under two samplers are two cells."""
    return ",".join(f"{k}={v}" for k, v in sorted(sampler.items()) if v is not None)


def pool_cells(rows: list[dict], policy_of=None) -> list[dict]:
    """One cell per (policy, method, d, h): successes and episodes summed over its evaluations.
    ``policy_of(run, method)`` names the policy (default: the run), so copies of one policy pool."""
    policy_of = policy_of or (lambda run, method: run)
    out: dict[tuple, dict] = {}
    for r in rows:
        key = (policy_of(r["run"], r["method"]), r["method"], r["d"], r["h"], sampler_key(r["sampler"]))
        c = out.setdefault(key, {"run": r["run"], "runs": [], "task": r["task"], "method": r["method"],
                                 "d": r["d"], "h": r["h"], "successes": 0, "episodes": 0, "evals": [],
                                 "sampler": r["sampler"]})
        if r["run"] not in c["runs"]:
            c["runs"].append(r["run"])
        c["successes"] += r["successes"]
        c["episodes"] += r["episodes"]
        c["evals"].append({"run": r["run"], "source": r["source"], "eval_seed": r["eval_seed"],
                           "episodes": r["episodes"], "success": r["successes"] / r["episodes"]})
    for c in out.values():
        c["success"] = c["successes"] / c["episodes"]
    return sorted(out.values(), key=lambda c: (c["task"], c["run"], c["method"], c["h"], c["d"]))


def pair_cells(sim: list[dict], offline: dict[tuple, dict]) -> tuple[list[dict], list[dict]]:
    """Join simulator cells with offline cells keyed (run, method, d, h, sampler_key), or
    (run, method, d, h) where the offline side has one sampler; returns (pairs, unmatched)."""
    pairs, missing = [], []
    for c in sim:
        k = (c["run"], c["method"], c["d"], c["h"])
        o = offline.get((*k, sampler_key(c.get("sampler") or {})), offline.get(k))
        if o is None or any(o.get(m) is None for m in METRICS):
            missing.append(c)
            continue
        pairs.append({**c, **{m: float(o[m]) for m in METRICS}})
    return pairs, missing


# ----------------------------------------------------------------------------- statistics

def rankdata(x) -> np.ndarray:
    """Ranks 1..n, ties given their average rank."""
    x = np.asarray(x, float)
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(len(x))
    ranks[order] = np.arange(1, len(x) + 1)
    for v in np.unique(x):
        tie = x == v
        if tie.sum() > 1:
            ranks[tie] = ranks[tie].mean()
    return ranks


def spearman(x, y) -> float:
    """Spearman's rho (nan when either side is constant or n < 3)."""
    if len(x) < 3:
        return float("nan")
    rx, ry = rankdata(x), rankdata(y)
    rx, ry = rx - rx.mean(), ry - ry.mean()
    den = np.sqrt((rx ** 2).sum() * (ry ** 2).sum())
    return float((rx * ry).sum() / den) if den > 0 else float("nan")


def stratified_rho(success, metric, strata) -> float:
    """n-weighted mean of the per-stratum Spearman rho (strata where it is defined)."""
    success, metric, strata = np.asarray(success, float), np.asarray(metric, float), np.asarray(strata)
    tot, n = 0.0, 0
    for s in np.unique(strata):
        m = strata == s
        r = spearman(success[m], metric[m])
        if np.isfinite(r):
            tot += r * m.sum()
            n += m.sum()
    return tot / n if n else float("nan")


def pair_concordance(success, metric, groups) -> dict:
    """Within each group, over the cell pairs whose success differs: the share the metric orders
    the same way (lower metric, higher success; a metric tie counts one half)."""
    success, metric, groups = np.asarray(success, float), np.asarray(metric, float), np.asarray(groups)
    agree, n = 0.0, 0
    for g in np.unique(groups):
        idx = np.flatnonzero(groups == g)
        for a in range(len(idx)):
            for b in range(a + 1, len(idx)):
                i, j = idx[a], idx[b]
                ds, dm = success[i] - success[j], metric[i] - metric[j]
                if ds == 0:
                    continue
                n += 1
                agree += 0.5 if dm == 0 else float(ds * dm < 0)
    return {"pairs": n, "agree": agree / n if n else float("nan")}


def _permute_within(values: np.ndarray, strata: np.ndarray, rng) -> np.ndarray:
    out = values.copy()
    for s in np.unique(strata):
        idx = np.flatnonzero(strata == s)
        out[idx] = values[rng.permutation(idx)]
    return out


def correlation(success, metric, strata, *, n_perm: int = 2000, n_boot: int = 2000, seed: int = 0) -> dict:
    """Stratified Spearman rho with a two-sided permutation p (success shuffled within strata) and a
    95 % bootstrap CI (cells resampled within strata)."""
    success, metric, strata = np.asarray(success, float), np.asarray(metric, float), np.asarray(strata)
    rho = stratified_rho(success, metric, strata)
    out = {"n": int(len(success)), "rho": rho, "agree": -rho, "p_perm": None, "ci95": None}
    if not np.isfinite(rho):
        return out
    rng = np.random.default_rng(seed)
    null = np.array([stratified_rho(_permute_within(success, strata, rng), metric, strata) for _ in range(n_perm)])
    null = null[np.isfinite(null)]
    out["p_perm"] = float((1 + (np.abs(null) >= abs(rho) - 1e-12).sum()) / (1 + len(null)))
    boots = []
    for _ in range(n_boot):
        idx = np.concatenate([rng.choice(np.flatnonzero(strata == s), (strata == s).sum())
                              for s in np.unique(strata)])
        b = stratified_rho(success[idx], metric[idx], strata[idx])
        if np.isfinite(b):
            boots.append(b)
    if boots:
        out["ci95"] = [float(np.percentile(boots, 2.5)), float(np.percentile(boots, 97.5))]
    return out


def concordance(success, metric, groups, *, n_perm: int = 2000, seed: int = 0) -> dict:
    """pair_concordance with a one-sided permutation p (success shuffled within groups)."""
    success, metric, groups = np.asarray(success, float), np.asarray(metric, float), np.asarray(groups)
    c = pair_concordance(success, metric, groups)
    c["p_perm"] = None
    if c["pairs"]:
        rng = np.random.default_rng(seed)
        null = np.array([pair_concordance(_permute_within(success, groups, rng), metric, groups)["agree"]
                         for _ in range(n_perm)])
        null = null[np.isfinite(null)]
        c["p_perm"] = float((1 + (null >= c["agree"] - 1e-12).sum()) / (1 + len(null)))
    return c


def clear_pairs(pairs: list[dict], z: float = 1.96) -> list[tuple[int, int]]:
    """Same-(task, d, h) cell pairs whose simulator success differs by more than z pooled SEs."""
    out = []
    for a in range(len(pairs)):
        for b in range(a + 1, len(pairs)):
            p, q = pairs[a], pairs[b]
            if (p["task"], p["d"], p["h"]) != (q["task"], q["d"], q["h"]):
                continue
            pool = (p["successes"] + q["successes"]) / (p["episodes"] + q["episodes"])
            se = np.sqrt(pool * (1 - pool) * (1 / p["episodes"] + 1 / q["episodes"]))
            if se > 0 and abs(p["success"] - q["success"]) > z * se:
                out.append((a, b))
    return out


def analyse(pairs: list[dict], *, n_perm: int = 2000, n_boot: int = 2000, seed: int = 0) -> dict:
    succ = np.array([p["success"] for p in pairs], float)
    task = np.array([p["task"] for p in pairs])
    group = np.array([f"{p['task']}|d={p['d']}|h={p['h']}" for p in pairs])
    series = np.array([f"{p['run']}|{p['method']}|h={p['h']}" for p in pairs])  # one policy+method, d varies
    res = {"per_task": {}, "pooled": {}, "across_d": {}, "across_methods": {}, "method_pairs": {},
           "method_pairs_by_task": {},
           "clear_method_pairs": {}}
    for m in METRICS:
        x = np.array([p[m] for p in pairs], float)
        for t in sorted(set(task)):
            k = task == t
            res["per_task"].setdefault(t, {})[m] = correlation(succ[k], x[k], task[k], n_perm=n_perm,
                                                               n_boot=n_boot, seed=seed)
        res["pooled"][m] = correlation(succ, x, task, n_perm=n_perm, n_boot=n_boot, seed=seed)
        res["across_d"][m] = correlation(succ, x, series, n_perm=n_perm, n_boot=n_boot, seed=seed)
        res["across_methods"][m] = correlation(succ, x, group, n_perm=n_perm, n_boot=n_boot, seed=seed)
        res["method_pairs"][m] = concordance(succ, x, group, n_perm=n_perm, seed=seed)
        for t in sorted(set(task)):
            k = task == t
            res["method_pairs_by_task"].setdefault(t, {})[m] = concordance(succ[k], x[k], group[k],
                                                                           n_perm=n_perm, seed=seed)
        cl = clear_pairs(pairs)
        agree = sum(0.5 if pairs[a][m] == pairs[b][m] else
                    float((pairs[a]["success"] - pairs[b]["success"]) * (pairs[a][m] - pairs[b][m]) < 0)
                    for a, b in cl)
        res["clear_method_pairs"][m] = {"pairs": len(cl), "agree": agree / len(cl) if cl else None,
                                        "disagree": [[_label(pairs[a]), _label(pairs[b])] for a, b in cl
                                                     if (pairs[a]["success"] - pairs[b]["success"])
                                                     * (pairs[a][m] - pairs[b][m]) > 0]}
    return res


def _finite(x):
    """JSON has no NaN: undefined statistics are written as null."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def _label(c: dict) -> str:
    return f"{Path(c['run']).name}:{c['method']}@d{c['d']}h{c['h']}"


# ----------------------------------------------------------------------------- offline scores

def _data_dir(run_dir: Path) -> str | None:
    """The run's data.dir, made absolute (a relative one is looked up from the run's ancestors)."""
    from remac_ft.config.loader import _resolved_from_run
    from remac_ft.config.recipes import read_recipe

    path = _resolved_from_run(str(run_dir))
    if path is None:
        return None
    d = Path(str((read_recipe(path).get("data") or {}).get("dir", "")))
    if not str(d) or d.is_absolute():
        return str(d) if str(d) else None
    for anc in [Path.cwd(), *run_dir.resolve().parents]:
        if (anc / d).is_dir():
            return str((anc / d).resolve())
    return None


def score_args(run_dir: Path, methods, delays, horizons, sampler: dict, samples: int, out: Path) -> list[str]:
    args = [f"ckpt={run_dir}", "methods=" + ",".join(methods), "delays=" + ",".join(map(str, delays)),
            "horizons=" + ",".join(map(str, horizons)), f"samples={samples}", f"out={out}"]
    data = _data_dir(run_dir)
    if data:
        args.append(f"data.dir={data}")
    for k, key in (("num_steps", "sampling.num_steps"), ("init", "sampling.init"), ("te_m", "eval.te_m"),
                   ("rtc_beta", "eval.rtc_beta"), ("bid_samples", "eval.bid_samples"), ("bid_rho", "eval.bid_rho")):
        if sampler.get(k) is not None:
            args.append(f"{key}={sampler[k]}")
    return args


def _covers(res: dict, needed: set[tuple], samples: int, sampler: dict) -> bool:
    cfg = res.get("config", {})
    if cfg.get("samples") != samples:
        return False
    if any(sampler.get(k) is not None and cfg.get(k) != sampler[k] for k in ("num_steps", "init")):
        return False
    have = {(c["method"], c["delay"], c["horizon"]) for c in res.get("cells", []) if c.get("l1") is not None}
    return needed <= have


def ensure_score(run_dir: Path, cells: list[dict], out: Path, samples: int, dry: bool = False) -> dict:
    """The offline score for ``cells`` (one run, one h): reused from out/results.json when it covers
    them, else computed by ``remac-ft score`` in-process. Returns {command, reused, result | error}."""
    needed = {(c["method"], c["d"], c["h"]) for c in cells}
    if len({h for _, _, h in needed}) != 1:
        raise ValueError("ensure_score takes the cells of one horizon (score refuses d > h pairs)")
    sampler = cells[0]["sampler"]
    prev = json.loads((out / "results.json").read_text()) if (out / "results.json").is_file() else None
    todo = set(needed)
    if prev is not None and not _covers(prev, needed, samples, sampler):
        todo |= {(c["method"], c["delay"], c["horizon"]) for c in prev.get("cells", [])}
    methods = sorted({m for m, _, _ in todo})
    delays = sorted({d for _, d, _ in todo})
    horizons = sorted({h for _, _, h in todo})
    args = score_args(run_dir, methods, delays, horizons, sampler, samples, out)
    info = {"run": str(run_dir), "out": str(out), "command": "remac-ft score " + " ".join(args)}
    if prev is not None and _covers(prev, needed, samples, sampler):
        return {**info, "reused": True, "result": prev}
    if dry:
        return {**info, "reused": False, "error": "not scored (--no-score)"}
    from remac_ft.config.loader import load_config
    from remac_ft.execution.offline import run_score

    t0 = time.time()
    try:
        res = run_score(load_config(args, command="score"))
    except Exception as ex:  # one run's failure (a missing policy, a dataset mismatch) leaves the others
        return {**info, "reused": False, "error": f"{type(ex).__name__}: {ex}"}
    return {**info, "reused": False, "wall_s": round(time.time() - t0, 1), "result": res}


def score_cells(run_dir: Path, cells: list[dict], out: Path, samples: int, dry: bool = False) -> list[dict]:
    """ensure_score for one run and h; when that fails (score stops at a method it cannot run,
    e.g. a2c2), each method alone in OUT_<method>, so one method's failure leaves the others.
    ``dry`` (--no-score) reads both layouts and computes neither."""
    s = ensure_score(run_dir, cells, out, samples, dry)
    methods = sorted({c["method"] for c in cells})
    if "error" not in s or len(methods) == 1:
        return [s]
    return [{**ensure_score(run_dir, [c for c in cells if c["method"] == m], out.with_name(f"{out.name}_{m}"),
                            samples, dry), "after": s["error"]} for m in methods]


def _is_run(p: Path) -> bool:
    return (p / "base").is_dir() or (p / "remac").is_dir()


def default_runs(root: Path, depth: int = 3) -> list[Path]:
    """Run directories (base/ or remac/) with simulator results, up to ``depth`` folders below
    root (the studies' finetunes lie at root/mc/<setup>/<finetune>_s<seed>); a run's own
    folders are not searched for runs."""
    out, level = [], [root] if root.is_dir() else []
    for _ in range(depth):
        nxt = []
        for d in level:
            for p in sorted(d.iterdir()):
                if not p.is_dir() or p.is_symlink() or p.name in ("offline_vs_sim", "claims", "study_log"):
                    continue
                (out if _is_run(p) else nxt).append(p)
        level = nxt
    return [p for p in sorted(out) if sim_cells(p)]


def score_name(run: Path, root: Path) -> str:
    """The run's folder under --score-root: its name for a run at root or root/abl (the first
    layout's scores stay reused), else its path below root joined by "__" (the studies' runs
    share names across setups: mc/moving_ref/official_s0, mc/moving_ref_diffusion/official_s0)."""
    try:
        rel = run.resolve().relative_to(root.resolve())
    except ValueError:
        return run.name
    return run.name if len(rel.parts) == 1 or rel.parts[0] == "abl" and len(rel.parts) == 2 else "__".join(rel.parts)


# ----------------------------------------------------------------------------- report

def _fmt(c: dict) -> str:
    if c.get("rho") is None or not np.isfinite(c["rho"]):
        return f"n={c['n']}: undefined"
    ci = c.get("ci95")
    ci_s = f" [{-ci[1]:+.2f}, {-ci[0]:+.2f}]" if ci else ""
    return f"agree {c['agree']:+.2f}{ci_s} p={c['p_perm']:.3f} (n={c['n']})"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="*",
                    help="run directories (default: every run under --runs-root with simulator cells)")
    ap.add_argument("--runs-root", default="/work/main/runs")
    ap.add_argument("--score-root", default=str(ROOT / "runs" / "offline_vs_sim"),
                    help="offline scores go to SCORE_ROOT/<run name>/h<h>")
    ap.add_argument("--samples", type=int, default=1, help="score's samples per query (1: no spread, cheapest)")
    ap.add_argument("--eval-seeds", default=None, help="only simulator cells on these eval.seed values (e.g. 1)")
    ap.add_argument("--no-score", action="store_true", help="use existing scores only")
    ap.add_argument("--perm", type=int, default=2000)
    ap.add_argument("--boot", type=int, default=2000)
    ap.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "offline_vs_sim.json"))
    args = ap.parse_args(argv)

    runs = [Path(r).resolve() for r in args.runs] or default_runs(Path(args.runs_root))
    seeds = None if args.eval_seeds is None else {int(s) for s in args.eval_seeds.split(",")}
    raw = [r for run in runs for r in sim_cells(run) if seeds is None or r["eval_seed"] in seeds]
    prints: dict[tuple, str] = {}

    def policy_of(run, method):
        if (run, method) not in prints:
            prints[(run, method)] = policy_fingerprint(Path(run), method)
        return prints[(run, method)]

    sim = pool_cells(raw, policy_of)
    load = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    print(f"{len(raw)} simulator cells from {len(runs)} runs -> {len(sim)} (policy, method, d, h) cells; {load}")
    for c in sim:
        if len(c["runs"]) > 1:
            print(f"  one policy in {', '.join(Path(r).name for r in c['runs'])} ({c['method']}, d={c['d']}, "
                  f"h={c['h']}): pooled, scored on {Path(c['run']).name}")

    offline, scores = {}, []
    for run in runs:
        for h in sorted({c["h"] for c in sim if c["run"] == str(run)}):
            cells = [c for c in sim if c["run"] == str(run) and c["h"] == h]
            # one score per sampler (an eval with sampling.init=noise on a prefix-start finetune):
            # the most common keeps the plain folder, the others get their settings as a suffix
            groups: dict[str, list[dict]] = {}
            for c in cells:
                groups.setdefault(sampler_key(c["sampler"]), []).append(c)
            first = max(groups, key=lambda k: len(groups[k]))
            for skey in sorted(groups, key=lambda k: (k != first, k)):
                out = Path(args.score_root) / score_name(run, Path(args.runs_root)) / f"h{h}"
                if skey != first:
                    out = out.with_name(out.name + "_" + hashlib.md5(skey.encode()).hexdigest()[:8])
                for s in score_cells(run, groups[skey], out, args.samples, dry=args.no_score):
                    res = s.pop("result", None)
                    scores.append(s)
                    tag = "reused" if s.get("reused") else (s.get("error") or f"scored in {s.get('wall_s')} s")
                    print(f"  {run.name} h={h} ({Path(s['out']).name}): {tag}", flush=True)
                    for c in (res or {}).get("cells", []):
                        offline.setdefault((str(run), c["method"], c["delay"], c["horizon"], skey), c)

    pairs, missing = pair_cells(sim, offline)
    stats = analyse(pairs, n_perm=args.perm, n_boot=args.boot)

    print(f"\n{len(pairs)} paired cells ({len(missing)} simulator cells without an offline score)")
    print("agree = -Spearman(sim success, offline metric): > 0 means lower offline error goes with higher success")
    def table(first: str, rows: list[tuple[str, dict]], fmt) -> None:
        print(f"| {first} | " + " | ".join(METRICS) + " |")
        print("|---|" + "---|" * len(METRICS))
        for label, row in rows:
            print(f"| {label} | " + " | ".join(fmt(row[m]) for m in METRICS) + " |")

    def conc(c):
        return "-" if not c["pairs"] else f"{c['agree']:.2f} of {c['pairs']}" + (
            f" p={c['p_perm']:.3f}" if c.get("p_perm") is not None else "")

    table("setting", [*stats["per_task"].items(), ("pooled (per-task rho, n-weighted)", stats["pooled"]),
                      ("across d only (per policy+method+h rho, n-weighted)", stats["across_d"]),
                      ("across methods only (per task+d+h rho, n-weighted)", stats["across_methods"])], _fmt)
    print("\nmethod comparison: share of same-(task, d, h) cell pairs the offline metric orders like the simulator")
    table("cells", [*((f"{t}, success differs", row) for t, row in stats["method_pairs_by_task"].items()),
                    ("all, success differs", stats["method_pairs"]),
                    ("all, success differs by > 1.96 SE", stats["clear_method_pairs"])], conc)
    for m in METRICS:
        for a, b in stats["clear_method_pairs"][m]["disagree"]:
            print(f"  {m} disagrees: {a} vs {b}")
    print("\ncells (success | l1 l1_exec jump):")
    for p in pairs:
        print(f"  {p['task']:<22} {_label(p):<48} {p['success']:.3f} ({p['episodes']:>3}) | "
              f"{p['l1']:.4f} {p['l1_exec']:.4f} {p['jump']:.4f}")

    cmd = "python benchmarks/offline_vs_sim.py " + " ".join(argv if argv is not None else sys.argv[1:])
    out = {"command": cmd.strip(), "date": time.strftime("%Y-%m-%d %H:%M:%S"), "load": load,
           "sign": "rho = Spearman(simulator success, offline metric); agree = -rho (> 0: offline agrees)",
           "runs": [str(r) for r in runs], "scores": scores, "pairs": pairs,
           "unmatched": [{k: c[k] for k in ("run", "method", "d", "h", "success")} for c in missing],
           "correlations": stats}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(_finite(out), indent=1) + "\n")
    print(f"\nwritten {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
