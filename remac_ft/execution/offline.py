"""``remac-ft score``: the delay protocol judged offline, on held-out recorded episodes.

A robot without a simulator still has its recordings. Along each held-out episode (the
validation split of ``data.val_fraction`` / ``data.split_seed``, the episodes the policy
never trained on) the policy is queried every h steps, as in ``remac-ft eval``; at a query
at t with delay d the robot would execute d actions before the new chunk arrives. Offline
those are the *recorded* actions t..t+d-1 (teacher forcing: the robot did what the
demonstrator did), so the prefix each method sees is

    A_p rows < d        = the recorded actions t..t+d-1       (the executed prefix)
    A_p rows d..P-h-1   = the method's own previous chunk, rows h+d..P-1
    A_p rows >= P-h     = 0                                    (SPEC section 4)

and the chunk is scored against the recorded actions t+d.. it would replace. No recorded
action past t+d-1 enters A_p, so no method sees what it is scored on. Per (method, d, h):

* ``l1``: mean |a_hat - a| over rows d..P-1 and the action dimensions, in units of the
  training split's action std (so no joint dominates by its range); ``l1_exec`` over the
  rows the robot would execute (d..h+d-1); ``l1_rows`` per row index;
* ``jump``: mean |a_hat_d - a_{t+d-1}| (std units), the step at the switch from the executed
  prefix to the new chunk; ``jump_recorded`` is the demonstrator's own step there;
* ``spread``: the std over ``eval.offline_samples`` samples of the same query (sampling
  noise, of the sampled chunk before te's blend), averaged over rows >= d; 0 for a
  deterministic sampler (ACT; REMAC with ``sampling.init=prefix``).

Every method of the harness that has an offline counterpart is scored (naive, rtc, remac,
ttrtc, te's blend of the chunks covering each step, bid, remac+rtc, ...); ``sync`` pauses
the robot during the delay, which a recording cannot show, so it is reported as not
applicable. Files: ``results.json`` (cells, means over h, settings), ``results.md``, ``results.png``.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch

from remac_ft.data.dataset import split_episodes
from remac_ft.execution.metrics import per_delay
from remac_ft.execution.report import atomic_write, write_json
from remac_ft.execution.strategies import MissingPolicy, NotApplicable, make_strategy, strategy_policy

SCORE_METRICS = (("l1", "l1 over rows >= d (action std units)"), ("l1_exec", "l1 over executed rows d..h+d-1"),
                 ("jump", "jump at the switch |a_d - a_{t+d-1}|"), ("spread", "spread over sampling noise"))
OFFLINE_NA = {"sync": "sync pauses the robot during the delay, which a recording cannot show"}
# A2C2 corrects each executed action from the observation of its own tick; scored offline it
# would see the demonstrator's states, not the ones its corrections lead to (not built)
OFFLINE_NA.update({m: f"{m}: the A2C2 head corrects every tick from that tick's observation, which a recording "
                      f"does not have for the corrected actions; score {m.split('+')[0] if '+' in m else 'naive'} "
                      f"offline and evaluate {m} in the simulator or on the robot"
                   for m in ("a2c2", "remac+a2c2", "ttrtc+a2c2")})


def _episodes(cfg, stats_dim: int):
    from remac_ft.tasks import task_kind

    kind = task_kind(cfg.task.name)
    directory = Path(cfg.data.dir)
    eps, cams = kind.load(cfg, directory, tuple(cfg.task.cameras), tuple(cfg.task.image_size))
    if eps.states[0].shape[1] != stats_dim:
        raise ValueError(f"{directory}: observation size {eps.states[0].shape[1]} does not match the policy's "
                         f"{stats_dim}; score the run on the dataset (and data.keys) it was trained on")
    _, val = split_episodes(len(eps.actions), float(cfg.data.val_fraction), int(cfg.data.split_seed))
    if not val:
        raise ValueError(f"{directory}: no held-out episode to score (data.val_fraction={cfg.data.val_fraction}, "
                         f"{len(eps.actions)} episodes); scoring on training episodes would flatter every "
                         f"method: record more episodes or raise data.val_fraction")
    return eps, val, cams


def score_cell(strategy, states, actions, images, delay: int, horizon: int, *, samples: int = 1,
               seed: int = 0, scale: np.ndarray, te_m: float = 0.01) -> dict:
    """One (method, d, h) over the episodes (lists of (T, S), (T, D), (T, n_cam, H, W, 3) | None)."""
    P, d, h = strategy.chunk_size, int(delay), int(horizon)
    n_ep = len(actions)
    lengths = [len(a) for a in actions]
    strategy.reset(seed)
    prev: list[np.ndarray | None] = [None] * n_ep
    hist: list[list[tuple[int, np.ndarray]]] = [[] for _ in range(n_ep)]
    err_sum, err_n = np.zeros(P), np.zeros(P)
    jumps, jumps_rec, spreads, queries = [], [], [], 0
    alt = torch.Generator(device=strategy.runner.device)
    for t in range(0, max(lengths), h):
        live = [e for e in range(n_ep) if t + (d if t else 0) < lengths[e]]
        if not live:
            break
        obs = {"state": np.stack([states[e][t] for e in live])}
        if images[0] is not None:
            obs["images"] = np.stack([images[e][t] for e in live])
        if t == 0:
            prefix, delays = None, np.zeros(len(live), np.int64)
        else:
            prefix = np.zeros((len(live), P) + actions[0].shape[1:], np.float32)
            for j, e in enumerate(live):
                idx = np.minimum(np.arange(t, t + d), lengths[e] - 1)
                prefix[j, :d] = actions[e][idx]
                prefix[j, d:P - h] = prev[e][h + d:P]
            delays = np.full(len(live), d, np.int64)
        chunks = strategy.propose(obs, prefix, delays, h)
        extra = []
        if t and samples > 1:
            main_gen = strategy.generator
            for s in range(1, samples):
                alt.manual_seed(int(seed) * 7919 + 104729 * s + t)
                strategy.generator = alt
                extra.append(strategy.propose(obs, prefix, delays, h))
            strategy.generator = main_gen
        for j, e in enumerate(live):
            c = raw = chunks[j]
            hist[e] = [(o, ch) for o, ch in hist[e] if o + P > t] + [(t, c)]
            prev[e] = c
            if t == 0:
                continue
            rows = [i for i in range(d, P) if t + i < lengths[e]]
            if not rows:
                continue
            queries += 1
            if strategy.ensemble:  # te: each step the weighted mean of the chunks covering it, oldest first
                out = np.array(c, copy=True)
                for i in rows:
                    cover = [ch[t + i - o] for o, ch in hist[e] if o <= t + i < o + P]
                    w = np.exp(-te_m * np.arange(len(cover)))
                    out[i] = (w[:, None] * np.stack(cover)).sum(0) / w.sum()
                c = out
            rec = actions[e]
            err = np.abs(c[rows] - rec[[t + i for i in rows]]) / scale
            err_sum[rows] += err.mean(1)
            err_n[rows] += 1
            if t + d - 1 >= 0:
                jumps.append(float((np.abs(c[d] - rec[t + d - 1]) / scale).mean()))
                jumps_rec.append(float((np.abs(rec[t + d] - rec[t + d - 1]) / scale).mean()))
            if extra:
                stack = np.stack([raw] + [x[j] for x in extra])[:, rows]  # the sampled chunks (before te's blend)
                spreads.append(float((stack.std(0) / scale).mean()))
    rows_l1 = [float(err_sum[i] / err_n[i]) if err_n[i] else None for i in range(P)]
    exec_rows = [i for i in range(d, min(P, h + d)) if err_n[i]]
    all_rows = [i for i in range(d, P) if err_n[i]]

    def wmean(rs):
        n = err_n[rs].sum()
        return float(err_sum[rs].sum() / n) if n else None

    return {"l1": wmean(all_rows), "l1_exec": wmean(exec_rows), "l1_rows": rows_l1,
            "jump": float(np.mean(jumps)) if jumps else None,
            "jump_recorded": float(np.mean(jumps_rec)) if jumps_rec else None,
            "spread": float(np.mean(spreads)) if spreads else (0.0 if samples > 1 else None),
            "queries": queries}


def _mean_over_h(group: list[dict]) -> dict:
    out = {}
    for k, _ in SCORE_METRICS + (("jump_recorded", ""),):
        vals = [c[k] for c in group if c.get(k) is not None]
        out[k] = float(np.mean(vals)) if vals else None
    return out


def markdown(res: dict) -> str:
    lines = [f"# offline delay score: {res['ckpt']}", "",
             f"{res['episodes']} held-out episodes of {res['data_dir']} (validation split); errors in units of "
             f"the training split's action std; rows >= d scored against the recorded actions.", ""]
    delays = res["delays"]
    for key, title in SCORE_METRICS:
        lines += [f"## {title} (mean over h)", "", "| method | " + " | ".join(f"d={d}" for d in delays) + " |",
                  "|---|" + "---|" * len(delays)]
        for m in res["methods"]:
            cells = []
            for d in delays:
                r = next((x for x in res["by_delay"] if x["method"] == m and x["delay"] == d), None)
                v = None if r is None else r.get(key)
                cells.append("-" if v is None else f"{v:.4f}")
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
        lines.append("")
    if res["not_applicable"]:
        lines += ["not applicable: " + "; ".join(f"{k}: {v}" for k, v in res["not_applicable"].items()), ""]
    return "\n".join(lines)


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for m in res["methods"]:
        rows = sorted((r for r in res["by_delay"] if r["method"] == m), key=lambda r: r["delay"])
        if not rows:
            continue
        ds = [r["delay"] for r in rows]
        axes[0].plot(ds, [r["l1"] for r in rows], marker="o", label=m)
        axes[1].plot(ds, [r["jump"] for r in rows], marker="o", label=m)
    axes[0].set(xlabel="delay d", ylabel="l1 over rows >= d (std units)", title="error vs the recording")
    axes[1].set(xlabel="delay d", ylabel="|a_d - a_{t+d-1}| (std units)", title="jump at the switch")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def run_score(cfg, run=None) -> dict:
    """Score the methods of ``cfg.eval`` on the held-out episodes of the run's dataset."""
    from remac_ft.execution.evaluate import _get, _runners, plan_cells, plan_inputs

    e = cfg.eval
    methods, delays, horizons, ckpt, run = plan_inputs(cfg, run, "score")
    base, remac, ttrtc = _runners(run, str(_get(cfg, "device", "cpu")))
    some = base or remac or ttrtc
    sizes = {r.chunk_size for r in (base, remac, ttrtc) if r is not None}
    if len(sizes) != 1:
        raise ValueError(f"the base and finetuned policies have different chunk sizes {sorted(sizes)}")
    chunk_size = sizes.pop()
    eps, val, _ = _episodes(cfg, some.policy.shape_meta.state_dim)
    skw = {"num_steps": _get(cfg.sampling, "num_steps", None), "init": _get(cfg.sampling, "init", "prefix"),
           "te_m": float(e.te_m), "bid_samples": int(e.bid_samples), "bid_rho": float(e.bid_rho),
           "rtc_beta": float(e.rtc_beta)}
    strategies, not_applicable, msgs = {}, {}, []
    for m in methods:
        if m in OFFLINE_NA:
            not_applicable[m] = OFFLINE_NA[m]
            continue
        strategy_policy(m)
        try:
            strategies[m] = make_strategy(m, base, remac, ttrtc=ttrtc, **skw)
        except NotApplicable as ex:
            not_applicable[m] = str(ex)
        except MissingPolicy as ex:
            raise MissingPolicy(f"{ex}; {ckpt or 'the run'} has none") from None
    todo, skipped = plan_cells(delays, horizons, chunk_size)
    for s in skipped:
        msgs.append(f"skipped (d={s['delay']}, h={s['horizon']}): {s['reason']}")
    for msg in list(not_applicable.values()) + msgs:
        warnings.warn(msg, stacklevel=2)
    states = [eps.states[i] for i in val]
    actions = [eps.actions[i] for i in val]
    images = [eps.images[i] for i in val]
    samples = max(1, int(_get(e, "offline_samples", 4)))
    threads = int(_get(e, "torch_threads", 1))
    prev_threads = torch.get_num_threads()
    cells = []
    try:
        if threads > 0:
            torch.set_num_threads(threads)
        for m, strat in strategies.items():
            scale = strat.runner.norm.stats["action_std"].cpu().numpy()
            for d, h in todo:
                with torch.no_grad() if strat.method != "rtc" else torch.enable_grad():
                    c = score_cell(strat, states, actions, images, d, h, samples=samples, seed=int(e.seed),
                                   scale=scale, te_m=float(e.te_m))
                cells.append({"method": m, "delay": d, "horizon": h, **c})
    finally:
        torch.set_num_threads(prev_threads)
    by_delay = per_delay(cells, strategies, delays, _mean_over_h)
    out_dir = Path(_get(cfg, "out", None) or (Path(ckpt) / "score" if ckpt else Path(cfg.run_dir) / "score"))
    res = {"ckpt": ckpt, "data_dir": str(cfg.data.dir), "task": str(cfg.task.name), "chunk_size": chunk_size,
           "episodes": len(val), "held_out": val, "methods": list(strategies), "delays": delays,
           "horizons": horizons, "config": {"samples": samples, "seed": int(e.seed), **skw},
           "cells": cells, "by_delay": by_delay, "skipped": skipped, "not_applicable": not_applicable,
           "warnings": msgs, "out_dir": str(out_dir)}
    write_json(out_dir / "results.json", res)
    atomic_write(out_dir / "results.md", markdown(res))
    plot(res, out_dir / "results.png")
    print(f"[remac-ft] offline score written to {out_dir} (results.json, results.md, results.png)")
    return res


def summary(res: dict) -> str:
    """The table `fit` prints for a run without a simulator: l1 and the jump, by delay."""
    parts = markdown(res).split("\n## ")
    return "\n## ".join([parts[0]] + [p for p in parts[1:] if p.startswith(("l1 over rows", "jump"))])
