"""What each method of issue 13's comparison costs beside its success (``costs.py --comparison``).

Three measurements, each interleaved (every round times every candidate, in a random
order, so the machine's load, which drifts on a shared machine, hits all of them alike),
medians of wall and thread-CPU time, one torch thread:

* ``training_costs``: the real ``RemacModule`` step (losses, backward, optimizer step; no
  Lightning loop around it) of every finetune of the comparison, resolved from the recipe
  the way ``remac-ft fit`` resolves it (presets included), against a plain LoRA step, at
  three points of the schedule (progress 0.1 / 0.5 / 0.9: sigma 1 / 0.5 / 0, q annealed)
  with the A~ cache warm (its steady state after the first pass over the data);
* ``latency_costs``: one query of each method at batch 1 as the harness makes it
  (``Strategy.propose``: normalization, BID's N candidates in one call and its choice,
  RTC's vector-Jacobian products), on the base or the merged finetune;
* ``sampler_costs``: ``predict_chunk`` alone with the prefix held, the held rows at the
  chunk's time vs the clean time (the two-time form samplers use, and the general
  per-token form they used before), at recipe sizes with fresh weights.

Merged models come from the real finetunes under ``--runs`` when they exist, else from
the microbenchmark's own few-step finetunes merged as ``remac-ft merge`` merges (latency
does not depend on the weights' values).
"""

from __future__ import annotations

import json
import os
import random
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from remac_ft.config.loader import load_config
from remac_ft.envs.aloha import state_dim
from remac_ft.execution.strategies import make_strategy
from remac_ft.execution.toy import identity_stats
from remac_ft.policies.base import ShapeMeta
from remac_ft.policies.registry import build_policy
from remac_ft.policies.runner import PolicyRunner
from remac_ft.remac.lora import merge
from remac_ft.remac.module import RemacModule

# the comparison's finetunes (studies/method_comparison.yaml finetunes): remac.* overrides
FINETUNES: dict[str, tuple[str, ...]] = {
    "lora": ("remac.prefix_mask=false", "remac.curriculum=false", "remac.delta_loss=false"),
    "ttrtc": ("remac.method=ttrtc",),
    "paper": ("remac.preset=paper",),
    "best": ("remac.preset=best",),
}
# method -> (finetune or None = the base, harness method, sampling start of prefix-held sampling)
METHODS: dict[str, tuple[str | None, str, str]] = {
    "naive": (None, "naive", "prefix"),
    "te": (None, "te", "prefix"),
    "bid": (None, "bid", "prefix"),
    "rtc": (None, "rtc", "prefix"),
    "lora": ("lora", "remac", "noise"),
    "ttrtc": ("ttrtc", "ttrtc", "noise"),
    "remac": ("paper", "remac", "prefix"),
    "remac_best": ("best", "remac", "noise"),
    "remac_best+rtc": ("best", "remac+rtc", "noise"),
}
PROGRESS = (0.1, 0.5, 0.9)
ROOT = Path(__file__).resolve().parents[1]


def interleaved(fns: dict, rounds: int, warmup: int = 3, seed: int = 0) -> dict:
    """{name: (median wall s, median thread-CPU s)} of ``2 * rounds`` timed calls each.

    Each round visits every candidate once, in a fresh random order, and makes one untimed
    call before two timed ones: the first call after another candidate pays for the switch
    (caches, the allocator), and a fixed order would bill that to whoever comes first."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    rng = random.Random(seed)
    names = list(fns)
    wall, cpu = {k: [] for k in fns}, {k: [] for k in fns}
    for _ in range(rounds):
        rng.shuffle(names)
        for k in names:
            fn = fns[k]
            fn()
            for _ in range(2):
                w, c = time.perf_counter(), time.thread_time()
                fn()
                cpu[k].append(time.thread_time() - c)
                wall[k].append(time.perf_counter() - w)
    return {k: (statistics.median(wall[k]), statistics.median(cpu[k])) for k in fns}


def recipe_config(recipe: str, overrides=(), finetune: str | None = None):
    return load_config([f"recipe={recipe}", *overrides, *(FINETUNES[finetune] if finetune else ())], command="fit")


def fresh_policy(cfg, base: str | None = None):
    """The recipe's policy: the base at ``base`` (a run's base directory) or fresh weights."""
    if base:
        from remac_ft.checkpoint import load_policy

        policy, stats, _ = load_policy(base)
        return policy, stats
    p = dict(cfg.policy)
    ptype = p.pop("type")
    cams = tuple(cfg.task.cameras) if cfg.task.obs == "pixels" else ()
    sm = ShapeMeta(state_dim(cfg.task.name, cfg.task.obs), 14, cams, tuple(cfg.task.image_size))
    torch.manual_seed(0)
    policy = build_policy(ptype, p, sm)
    return policy, identity_stats(sm.state_dim, sm.action_dim)


def batches(policy, b: int, k: int, seed: int = 0) -> list[dict]:
    g = torch.Generator().manual_seed(seed)
    sm = policy.shape_meta
    return [{"state": torch.randn(b, sm.state_dim, generator=g),
             "actions": torch.randn(b, policy.chunk_size, policy.action_dim, generator=g),
             "is_pad": torch.zeros(b, policy.chunk_size, dtype=torch.bool),
             "index": torch.arange(i * b, (i + 1) * b)} for i in range(k)]


def training_costs(recipe: str, overrides=(), base: str | None = None, rounds: int = 5, steps: int = 10,
                   n_batches: int = 4) -> tuple[dict, dict]:
    """Step times of every finetune (ms, per progress point) and the modules (for merging)."""
    modules, data = {}, None
    for name in FINETUNES:
        cfg = recipe_config(recipe, overrides, name)
        policy, _ = fresh_policy(cfg, base)
        policy.train()
        bs = int(cfg.remac.train.batch_size)
        data = data or batches(policy, bs, n_batches)
        m = RemacModule(policy, cfg.remac, num_steps=int(cfg.sampling.num_steps),
                        total_steps=int(cfg.remac.train.max_steps), dataset_size=bs * n_batches)
        if m.cache is not None:  # warm: every example's A~ drawn once, as after the first pass
            for bt in data:
                m.base_samples({"state": bt["state"]}, bt["index"])
        modules[name] = (m, m.configure_optimizers()["optimizer"])
    it = {"i": 0}

    def step(name: str, progress: float):
        m, opt = modules[name]
        m.progress = lambda: progress  # the schedule's point (no Trainer: global_step is 0)
        bt = data[it["i"] % len(data)]
        it["i"] += 1
        loss, _ = m.compute_losses(bt)
        opt.zero_grad()
        loss.backward()
        opt.step()

    times = {(n, p): [] for n in FINETUNES for p in PROGRESS}
    for name in FINETUNES:
        for p in PROGRESS:
            step(name, p)  # warm-up
    for _ in range(rounds):
        for name in FINETUNES:
            for p in PROGRESS:
                for _ in range(steps):
                    t0 = time.perf_counter()
                    step(name, p)
                    times[(name, p)].append(time.perf_counter() - t0)
    res = {name: {str(p): 1e3 * statistics.median(times[(name, p)]) for p in PROGRESS} for name in FINETUNES}
    for name in FINETUNES:
        res[name]["mean"] = statistics.mean(res[name][str(p)] for p in PROGRESS)
        res[name]["steps_timed"] = rounds * steps * len(PROGRESS)
    return res, {n: m for n, (m, _) in modules.items()}


def merged_policies(recipe: str, overrides, modules: dict, runs: Path | None, seed: int = 0) -> dict:
    """finetune -> (merged policy in eval mode, where it came from)."""
    from remac_ft.remac.export import load_remac_merged

    out = {}
    for name, m in modules.items():
        sub = "ttrtc" if name == "ttrtc" else "remac"
        real = runs / f"{name}_s{seed}" / sub if runs else None
        if real is not None and (real / "config.json").exists():
            out[name] = (load_remac_merged(real)[0], os.path.relpath(real.resolve(), ROOT))
        else:
            out[name] = (merge(m.peft).eval(), "the microbenchmark's few-step finetune, merged")
    return out


def latency_costs(base, stats, merged: dict, cfg, h: int, d: int, rounds: int) -> dict:
    """method -> (median wall ms, median CPU ms) of one harness query at batch 1."""
    rng = np.random.default_rng(0)
    sdim = base.shape_meta.state_dim
    obs = {"state": rng.standard_normal((1, sdim)).astype(np.float32)}
    base_runner = PolicyRunner(base.eval(), stats)
    prev = base_runner.predict(obs, None, 0, method="none")
    prefix = np.zeros_like(prev)
    prefix[:, : base.chunk_size - h] = prev[:, h:]
    n = int(cfg.sampling.num_steps)
    fns = {}
    for method, (ft, harness, init) in METHODS.items():
        runner = base_runner if ft is None else PolicyRunner(merged[ft][0], stats)
        role = "ttrtc" if harness == "ttrtc" else ("remac" if ft else "base")
        e = cfg.eval
        s = make_strategy(harness, **{role: runner}, num_steps=n, init=init, te_m=float(e.te_m),
                          bid_samples=int(e.bid_samples), bid_rho=float(e.bid_rho), rtc_beta=float(e.rtc_beta))
        s.reset(0)
        delays = np.array([d])
        fns[method] = (lambda s=s: s.propose(obs, prefix, delays, h))
    with torch.no_grad():
        res = interleaved(fns, rounds)
    return {k: (1e3 * w, 1e3 * c) for k, (w, c) in res.items()}


def general_form(policy):
    """A copy of ``policy.net.forward`` that takes the general per-token path for a two-time
    ``fixed`` (the path the samplers took before the two-time form): for the comparison."""
    orig = policy.net.forward

    def fwd(x, obs_tokens, t, token_mask=None, token_t=None, fixed=None):
        if fixed is not None:
            token_t = fixed.token_times(t)
        return orig(x, obs_tokens, t, token_mask, token_t)
    return orig, fwd


def sampler_costs(recipe: str, rounds: int, d: int = 2) -> dict:
    """predict_chunk at batch 1: naive; prefix held with the chunk's time; the same with every
    step's modulation precomputed the way the two-time form does it (rows at the clean time:
    none; what chunk-time sampling would cost with that precompute); clean time in the
    two-time form; clean time by the general per-token path. Also the largest difference
    between the chunks of the forms that compute the same function."""
    cfg = recipe_config(recipe)
    policy, _ = fresh_policy(cfg)
    policy.eval()
    n = int(cfg.sampling.num_steps)
    g = torch.Generator().manual_seed(0)
    obs = {"state": torch.randn(1, policy.shape_meta.state_dim, generator=g)}
    prefix = torch.randn(1, policy.chunk_size, policy.action_dim, generator=g)
    fast, general = general_form(policy)
    clean_time = policy._clean_time

    def no_clean_rows(rows, tokens, steps=None):
        return None if rows is None else policy.net.fixed_time_steps(
            policy.clean_time, torch.zeros_like(rows), tokens.shape[1], steps)

    def run(mode, gen=None):
        def fn():
            policy.config.prefix_time = "chunk" if mode in ("naive", "chunk", "chunk_precomputed") else "clean"
            policy.net.forward = general if mode == "clean_general" else fast
            policy._clean_time = no_clean_rows if mode == "chunk_precomputed" else clean_time
            if mode == "naive":
                return policy.predict_chunk(obs, None, 0, method="none", num_steps=n, generator=gen)
            return policy.predict_chunk(obs, prefix, d, method="hold", init="noise", num_steps=n, generator=gen)
        return fn

    modes = ("naive", "chunk", "chunk_precomputed", "clean", "clean_general")
    with torch.no_grad():
        out = {m: run(m, torch.Generator().manual_seed(1))() for m in modes}
        res = interleaved({m: run(m) for m in modes}, rounds)
    policy.net.forward = fast
    policy.config.prefix_time = "chunk"
    del policy._clean_time
    row = {"recipe": recipe, "policy": str(cfg.policy.type), "chunk_size": policy.chunk_size,
           "dim": int(cfg.policy.dim), "num_layers": int(cfg.policy.num_layers), "num_steps": n, "d": d,
           "rounds": rounds,
           "max_abs_diff_clean_vs_general": (out["clean"] - out["clean_general"]).abs().max().item(),
           "max_abs_diff_chunk_precomputed_vs_chunk": (out["chunk_precomputed"] - out["chunk"]).abs().max().item()}
    for m, (w, c) in res.items():
        row[f"{m}_ms"], row[f"{m}_cpu_ms"] = 1e3 * w, 1e3 * c
    for m in ("chunk_precomputed", "clean", "clean_general"):
        row[f"{m}_over_chunk"] = res[m][0] / res["chunk"][0]
        row[f"{m}_over_chunk_cpu"] = res[m][1] / res["chunk"][1]
    row["clean_over_chunk_precomputed_cpu"] = res["clean"][1] / res["chunk_precomputed"][1]
    return row


def finetune_wall_times(runs: Path | None) -> dict:
    """finetune -> {seed: wall_time_s} recorded by the real finetunes under ``runs``."""
    out: dict[str, dict[int, float]] = {}
    if runs is None or not runs.exists():
        return out
    for cfgf in sorted(runs.glob("*_s*/*/config.json")):
        if cfgf.parent.name not in ("remac", "ttrtc"):
            continue
        name, _, seed = cfgf.parent.parent.name.rpartition("_s")
        m = json.loads(cfgf.read_text()).get("metrics") or {}
        if name in FINETUNES and seed.isdigit() and m.get("wall_time_s") is not None:
            out.setdefault(name, {})[int(seed)] = float(m["wall_time_s"])
    return out
