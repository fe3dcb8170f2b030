"""``remac-ft eval``: every (method, d, h) under the async protocol, with tables and a plot.

``run_eval(cfg)`` reads ``cfg.eval.*``, ``cfg.sampling.*``, ``cfg.task.*``, ``cfg.ckpt`` and
``cfg.run_dir`` of a RecipeConfig, evaluates each method on the same evaluation seeds (so
methods are compared episode for episode), and writes into ``cfg.out`` if set, else
``<ckpt>/eval`` when ckpt is a run directory (results stay beside what was evaluated),
else ``<run_dir>/eval``:

* ``results.json``: config, per-(method, d, h) cells, per-(method, d) means over the valid
  h, the skipped (d, h) pairs, the methods not applicable to the policy, warnings;
* ``episodes.jsonl``: one line per episode (return, success, steps, smoothness, the true
  delay and the estimate of every query, the displacement if any);
* ``results.md``: a table per metric (methods by delay) and per-h tables;
* ``results.png``: success vs d with Wilson bands, and steps to success.

The task (name, observations, cameras, image size) is the run's: a policy only works on
what it was trained on. ``task.episode_len`` comes from ``cfg`` (an evaluation choice).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import torch
from tqdm import tqdm

from remac_ft.envs.factory import make_vector_env, state_dim
from remac_ft.execution.delays import DELAY_MODELS, pair_error, valid_horizons
from remac_ft.execution.executor import run_episodes
from remac_ft.execution.metrics import aggregate, episode_metrics, per_delay
from remac_ft.execution.report import atomic_write, markdown, plot, write_json
from remac_ft.execution.strategies import MissingPolicy, NotApplicable, make_strategy, strategy_policy
from remac_ft.execution.traces import load_trace
from remac_ft.policies.runner import PolicyRunner
from remac_ft.seeds import eval_seeds


def _as_list(value, kind) -> list:
    if isinstance(value, str):
        return [kind(v.strip()) for v in value.split(",") if v.strip()]
    if isinstance(value, (int, float)):
        return [kind(value)]
    return [kind(v) for v in value]


def _get(section, key, default):
    try:
        v = section.get(key, default)
    except AttributeError:
        v = getattr(section, key, default)
    return default if v is None else v


def plan_cells(delays: list[int], horizons, chunk_size: int) -> tuple[list[tuple[int, int]], list[dict]]:
    """The (d, h) pairs to run and the skipped ones with the reason (never dropped silently)."""
    todo, skipped = [], []
    for d in delays:
        hs = valid_horizons(d, chunk_size) if horizons == "all" else _as_list(horizons, int)
        if horizons == "all" and not hs:
            skipped.append({"delay": d, "horizon": None,
                            "reason": f"no valid h for d={d} with P={chunk_size} (needs d <= h <= P - d)"})
        for h in hs:
            err = pair_error(d, h, chunk_size)
            if err:
                skipped.append({"delay": d, "horizon": h, "reason": err})
            else:
                todo.append((d, h))
    return todo, skipped


def _load(path: str):
    from remac_ft.runs import load_run

    return load_run(path)


def _runners(run, device: str):
    base = PolicyRunner(*run.base, device=device) if run.base is not None else None
    remac = PolicyRunner(*run.remac, device=device) if run.remac is not None else None
    ttrtc = getattr(run, "ttrtc", None)
    return base, remac, (PolicyRunner(*ttrtc, device=device) if ttrtc is not None else None)


def _vlash_runner(run, device: str):
    v = getattr(run, "vlash", None)
    return PolicyRunner(*v, device=device) if v is not None else None


def _heads(run, device: str) -> dict:
    from remac_ft.a2c2.runner import HeadRunner

    return {role: HeadRunner(h, stats, role, device) for role, (h, stats, _) in (getattr(run, "a2c2", None) or {}).items()}


def _out_dir(cfg, ckpt: str) -> Path:
    """cfg.out; else beside the evaluated run (ckpt is a run directory); else <run_dir>/eval."""
    if _get(cfg, "out", None):
        return Path(cfg.out)
    if ckpt and any((Path(ckpt) / sub).is_dir() for sub in ("base", "remac", "ttrtc", "vlash")):
        return Path(ckpt) / "eval"
    if _get(cfg, "run_dir", None):
        return Path(cfg.run_dir) / "eval"
    return Path(ckpt or ".") / "eval"


def plan_inputs(cfg, run, command: str):
    """What ``eval`` and ``score`` both read first: (methods, delays, horizons, ckpt, run),
    the run loaded from ``ckpt=`` (or ``run_dir``) unless given."""
    e = cfg.eval
    methods = _as_list(e.methods, str)
    delays = _as_list(e.delays, int)
    horizons = e.horizons if isinstance(e.horizons, str) and e.horizons == "all" else _as_list(e.horizons, int)
    ckpt = str(_get(cfg, "ckpt", None) or _get(cfg, "run_dir", None) or "")
    if run is None:
        if not ckpt:
            raise ValueError(f"{command} needs ckpt=RUN (a run directory or a policy checkpoint)")
        run = _load(ckpt)
    return methods, delays, horizons, ckpt, run


def run_eval(cfg, run=None) -> dict:
    """Evaluate the methods of ``cfg.eval`` on the run at ``cfg.ckpt``; returns the results
    dict that ``results.json`` holds. ``run`` (an object like ``remac_ft.runs.LoadedRun``)
    skips loading, for tests and notebooks."""
    e = cfg.eval
    methods, delays, horizons, ckpt, run = plan_inputs(cfg, run, "eval")
    delay_model = str(e.delay_model)
    if delay_model not in DELAY_MODELS:
        raise ValueError(f"eval.delay_model must be one of {', '.join(DELAY_MODELS)}; got {delay_model!r}")
    base, remac, ttrtc = _runners(run, str(_get(cfg, "device", "cpu")))
    heads = _heads(run, str(_get(cfg, "device", "cpu")))
    vlash = _vlash_runner(run, str(_get(cfg, "device", "cpu")))

    recipe = _get(cfg, "name", "custom")
    recipe = "NAME" if recipe == "custom" else recipe
    for m in methods:
        role = strategy_policy(m)
        if role == "remac" and remac is None:
            raise MissingPolicy(
                f"method {m!r} needs a REMAC policy, but {ckpt or 'the run'} has none: finetune one with "
                f"`remac-ft fit recipe={recipe} run_dir={ckpt or 'RUN'}` first"
            )
        if role == "ttrtc" and ttrtc is None:
            raise MissingPolicy(
                f"method {m!r} needs a training-time RTC policy, but {ckpt or 'the run'} has none: finetune one "
                f"with `remac-ft fit recipe={recipe} run_dir={ckpt or 'RUN'} remac.method=ttrtc` first"
            )
        if role == "vlash" and vlash is None:
            raise MissingPolicy(
                f"method {m!r} needs a VLASH finetune, but {ckpt or 'the run'} has none: finetune one "
                f"with `remac-ft fit recipe={recipe} run_dir={ckpt or 'RUN'} remac.method=vlash` first"
            )
        if role == "base" and base is None:
            raise MissingPolicy(
                f"method {m!r} needs the base (pretrained) policy, but {ckpt or 'the run'} has only a REMAC "
                f"checkpoint: pass the run directory (with base/) or train one with `remac-ft pretrain recipe=NAME`"
            )
    sizes = {r.chunk_size for r in (base, remac, ttrtc, vlash) if r is not None}
    if len(sizes) != 1:
        raise ValueError(f"the base and finetuned policies have different chunk sizes {sorted(sizes)}")
    chunk_size = sizes.pop()

    task = dict(getattr(run, "task", None) or {})
    for k in ("name", "obs", "cameras", "image_size"):
        task.setdefault(k, cfg.task[k])
    task["cameras"], task["image_size"] = list(task["cameras"]), list(task["image_size"])
    task["episode_len"] = int(cfg.task.episode_len)
    msgs: list[str] = []
    if cfg.task.name != task["name"]:
        msgs.append(f"task.name={cfg.task.name} differs from the run's task {task['name']}; "
                    f"evaluating on {task['name']}")
    from remac_ft.tasks import is_simulated

    if not is_simulated(task["name"]):
        raise ValueError(f"the run's task is {task['name']} (a recorded dataset, no simulator): judge it offline "
                         f"on its held-out episodes with `remac-ft score ckpt={ckpt or 'RUN'}`")
    want = state_dim(task["name"], task["obs"])
    for r in (base, remac, ttrtc, vlash):
        if r is not None and r.policy.shape_meta.state_dim != want:
            raise ValueError(
                f"the policy takes state_dim={r.policy.shape_meta.state_dim} but {task['name']} with "
                f"{task['obs']} observations gives {want}"
            )

    episodes = int(e.episodes)
    seeds = eval_seeds(int(e.seed), episodes)
    used = set(seeds) & set(getattr(run, "data_seeds", None) or [])
    if used:
        raise ValueError(
            f"evaluation seeds {sorted(used)[:5]} were used to record the training demonstrations; "
            f"refusing to evaluate on training placements (choose another eval.seed)"
        )

    trace = None
    if delay_model == "replay":
        # the delays are the trace's (beyond d <= min(h, P - h)); the cell's d is their median
        trace = load_trace(_get(e, "trace", None) or "")
        if _get(e, "replay_inflight", None) is not None:  # the same delays under another schedule
            trace.estimator["inflight"] = int(e.replay_inflight)
            trace.estimator.pop("within", None)  # an explicit count: no limit, as on the robot
        if _get(e, "replay_within", None) is not None:  # pipelined only while the estimate <= it
            trace.estimator["within"] = int(e.replay_within)
        hs = _as_list(horizons, int) if horizons != "all" else [int(trace.estimator.get("h") or chunk_size // 2)]
        bad = [h for h in hs if not 1 <= h <= chunk_size]
        if bad:
            raise ValueError(f"eval.horizons {bad} are not in [1, P={chunk_size}]")
        todo, skipped, delays = [(trace.median_delay, h) for h in hs], [], [trace.median_delay]
        if trace.estimator.get("h") not in (None, *hs):
            msgs.append(f"the trace {trace.path} was recorded at h={trace.estimator['h']}; replaying at h={hs}")
        missing = [s for s in seeds if s not in {ep.seed for ep in trace.episodes}]
        if missing:
            msgs.append(f"{len(missing)} evaluation seeds are not in the trace {trace.path} (e.g. {missing[0]}); "
                        f"they replay its episodes by position")
    else:
        todo, skipped = plan_cells(delays, horizons, chunk_size)
    q_max = getattr(run, "q_max", None)
    trained_q_max = {"remac": q_max, "ttrtc": getattr(run, "ttrtc_q_max", None),
                     "vlash": getattr(run, "vlash_q_max", None)}
    skw = {"num_steps": _get(cfg.sampling, "num_steps", None), "init": _get(cfg.sampling, "init", "prefix"),
           "te_m": float(e.te_m), "bid_samples": int(e.bid_samples), "bid_rho": float(e.bid_rho),
           "rtc_beta": float(e.rtc_beta), "vlash_from": int(_get(e, "vlash_from", 0)),
           "min_delay": int(_get(e, "min_delay", 0))}
    strategies, not_applicable = {}, {}
    for m in methods:
        try:
            strategies[m] = make_strategy(m, base, remac, ttrtc=ttrtc, heads=heads, vlash=vlash, **skw)
        except NotApplicable as ex:
            not_applicable[m] = str(ex)
            msgs.append(str(ex))
        role_q_max = trained_q_max.get(strategy_policy(m))
        if role_q_max is not None:
            over = sorted({d for d, _ in todo if d > role_q_max})
            if over:
                msgs.append(f"{m}: delays {over} exceed the {strategy_policy(m)} policy's trained q_max={role_q_max}")
    for s in skipped:
        msgs.append(f"skipped (d={s['delay']}, h={s['horizon']}): {s['reason']}")
    for msg in msgs:
        warnings.warn(msg, stacklevel=2)

    threads = int(_get(e, "torch_threads", 1))
    ecfg = {
        "episodes": episodes, "seed": int(e.seed), "delay_model": delay_model, "window": int(e.window),
        "action_noise_std": float(e.action_noise_std), "displace_prob": float(e.displace_prob),
        "displace_max": float(e.displace_max), "stop_on_success": bool(_get(e, "stop_on_success", False)),
        "trace": None if trace is None else trace.path,
        "replay_inflight": None if trace is None else int(trace.estimator.get("inflight", 1)),
        "replay_within": None if trace is None else trace.estimator.get("within"),
        "num_envs": int(e.num_envs), "workers": int(e.workers), "torch_threads": threads, **skw,
    }
    out_dir = _out_dir(cfg, ckpt)
    cells, lines = [], []
    n_envs = max(1, min(int(e.num_envs), episodes))
    run_kw = {"episode_len": task["episode_len"], "delay_model": delay_model, "window": ecfg["window"],
              "action_noise_std": ecfg["action_noise_std"], "displace_prob": ecfg["displace_prob"],
              "displace_max": ecfg["displace_max"], "stop_on_success": ecfg["stop_on_success"], "trace": trace}
    if strategies and todo:
        prev_threads, env, bar = torch.get_num_threads(), None, None
        try:
            if threads > 0:
                # the env workers use the other cores; a multi-threaded policy call then fights
                # them (measured 30x slower lockstep evaluation with 2 threads on 2 busy cores)
                torch.set_num_threads(threads)
            env = make_vector_env(task["name"], n_envs, int(e.workers), task["obs"], task["cameras"],
                                  task["image_size"], task["episode_len"])
            bar = tqdm(total=len(strategies) * len(todo) * episodes, unit="ep", desc="eval", dynamic_ncols=True)
            for m, strat in strategies.items():
                for d, h in todo:
                    bar.set_postfix_str(f"{m} d={d} h={h}")
                    eps = []
                    for i in range(0, episodes, n_envs):
                        batch = seeds[i:i + n_envs]
                        logs = run_episodes(env, strat, batch, horizon=h, delay=d, **run_kw)
                        eps += [episode_metrics(log) for log in logs]
                        bar.update(len(batch))
                    cells.append({"method": m, "delay": d, "horizon": h, **aggregate(eps)})
                    lines += [json.dumps({"method": m, "delay": d, "horizon": h, **ep}) for ep in eps]
        finally:
            if bar is not None:
                bar.close()
            if env is not None:
                env.close()
            torch.set_num_threads(prev_threads)

    by_delay = per_delay(cells, strategies, delays)
    res = {
        "ckpt": ckpt, "task": task, "chunk_size": chunk_size, "q_max": q_max,
        "policies": {k: (None if r is None else r.policy.policy_type or type(r.policy).__name__)
                     for k, r in (("base", base), ("remac", remac), ("ttrtc", ttrtc), ("vlash", vlash))},
        "a2c2_heads": sorted(heads),
        "methods": methods, "delays": delays, "horizons": horizons, "config": ecfg,
        "seeds": {"first": seeds[0], "count": len(seeds)},
        "cells": cells, "by_delay": by_delay, "skipped": skipped,
        "not_applicable": not_applicable, "warnings": msgs, "out_dir": str(out_dir),
    }
    atomic_write(out_dir / "episodes.jsonl", "\n".join(lines) + ("\n" if lines else ""))
    write_json(out_dir / "results.json", res)
    atomic_write(out_dir / "results.md", markdown(res))
    plot(res, out_dir / "results.png")
    print(f"[remac-ft] evaluation written to {out_dir} (results.json, results.md, results.png)")
    return res
