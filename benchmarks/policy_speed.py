"""Policy costs on this machine: training throughput, inference latency, and REMAC's costs.

    python benchmarks/policy_speed.py                       # recipe-sized policies, fresh weights
    python benchmarks/policy_speed.py --recipes act_transfer_cube --out benchmarks/results/policy_speed.json

For each recipe's policy it prints
* training throughput (samples/s) of the base loss, batch = the recipe's pretrain batch size;
* inference latency per chunk (ms) at batch 1 and 16 (plain sampling);
* a REMAC step vs a plain-LoRA step on the same batch (target <= 2x), with the
  self-conditioning cache warm (steady state) and cold (every A~ computed);
* merged-model latency / base latency (target <= 1.02) and the trainable-parameter fraction;
* for policies with per-token time (flow, diffusion): a training-time RTC step vs a plain
  LoRA step, and prefix-held sampling at batch 1 (d = 2) with the held rows at the clean
  time vs at the chunk's time (what per-token time adds to a merged policy's latency).
Timings are medians of repeated runs; nothing here is a pass/fail test.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

from remac_ft.config.loader import load_config
from remac_ft.envs.aloha import state_dim
from remac_ft.policies.base import ShapeMeta
from remac_ft.policies.registry import build_policy
from remac_ft.remac.lora import merge, trainable_fraction
from remac_ft.remac.module import RemacModule
from remac_ft.training.module import base_loss


def median_time(fn, repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def make_batch(policy, b: int, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    sm = policy.shape_meta
    batch = {"state": torch.randn(b, sm.state_dim, generator=g),
             "actions": torch.randn(b, policy.chunk_size, policy.action_dim, generator=g),
             "is_pad": torch.zeros(b, policy.chunk_size, dtype=torch.bool), "index": torch.arange(b)}
    if sm.cameras:
        batch["images"] = torch.rand(b, len(sm.cameras), 3, *sm.image_size, generator=g)
    return batch


def bench_recipe(name: str, repeats: int) -> dict:
    cfg = load_config([f"recipe={name}"], command="fit")
    p = dict(cfg.policy)
    ptype = p.pop("type")
    cams = tuple(cfg.task.cameras) if cfg.task.obs == "pixels" else ()
    sm = ShapeMeta(state_dim(cfg.task.name, cfg.task.obs), 14, cams, tuple(cfg.task.image_size))
    torch.manual_seed(0)
    policy = build_policy(ptype, p, sm)
    bs = int(cfg.pretrain.batch_size)
    batch = make_batch(policy, bs)
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-4)

    def train_step():
        loss, _ = base_loss(policy, batch)
        opt.zero_grad()
        loss.backward()
        opt.step()

    policy.train()
    t_train = median_time(train_step, repeats)
    policy.eval()
    res = {"recipe": name, "policy": ptype, "parameters": sum(x.numel() for x in policy.parameters()),
           "train_batch": bs, "train_samples_per_s": bs / t_train}
    with torch.no_grad():
        for b in (1, 16):
            obs = {k: v for k, v in make_batch(policy, b).items() if k in ("state", "images")}
            res[f"latency_ms_b{b}"] = 1e3 * median_time(lambda: policy.predict_chunk(obs, num_steps=int(cfg.sampling.num_steps)), repeats)

    # REMAC vs plain LoRA on the same batch
    def module_step(module):
        o = module.configure_optimizers()["optimizer"]

        def step():
            loss, _ = module.compute_losses(batch)
            o.zero_grad()
            loss.backward()
            o.step()
        return step

    rc = cfg.remac.copy()
    OmegaConf.set_struct(rc, False)
    plain = rc.copy()
    plain.prefix_mask = plain.curriculum = plain.delta_loss = False
    m_plain = RemacModule(build_policy(ptype, p, sm), plain, num_steps=int(cfg.sampling.num_steps), total_steps=100)
    t_plain = median_time(module_step(m_plain), repeats)
    # sigma = 0 from the start: every sample self-conditioned (the most expensive regime)
    full = rc.copy()
    full.sigma_schedule, full.sigma_value = "constant", 0.0
    m_warm = RemacModule(build_policy(ptype, p, sm), full, num_steps=int(cfg.sampling.num_steps), total_steps=100,
                         dataset_size=bs)
    t_warm = median_time(module_step(m_warm), repeats)  # cache filled by the warm-up steps
    m_cold = RemacModule(build_policy(ptype, p, sm), full, num_steps=int(cfg.sampling.num_steps), total_steps=100,
                         dataset_size=None)
    t_cold = median_time(module_step(m_cold), repeats)
    n_tr, n_tot = trainable_fraction(m_plain.peft)
    res.update({"plain_lora_step_ms": 1e3 * t_plain, "remac_step_ms_cached": 1e3 * t_warm,
                "remac_step_ms_uncached": 1e3 * t_cold, "remac_over_lora_cached": t_warm / t_plain,
                "remac_over_lora_uncached": t_cold / t_plain, "trainable_fraction": n_tr / n_tot})

    # merged latency vs base latency at batch 1
    base = build_policy(ptype, p, sm).eval()
    merged = merge(m_plain.peft).eval()
    obs1 = {k: v for k, v in make_batch(base, 1).items() if k in ("state", "images")}
    with torch.no_grad():
        tb = median_time(lambda: base.predict_chunk(obs1, num_steps=int(cfg.sampling.num_steps)), repeats)
        tm = median_time(lambda: merged.predict_chunk(obs1, num_steps=int(cfg.sampling.num_steps)), repeats)
    res.update({"base_latency_ms_b1": 1e3 * tb, "merged_latency_ms_b1": 1e3 * tm, "merged_over_base": tm / tb})
    if hasattr(base.config, "prefix_time"):
        res.update(per_token_costs(base, obs1, module_step, rc, (ptype, p, sm), int(cfg.sampling.num_steps),
                                   t_plain, repeats))
    return res


def per_token_costs(base, obs1, module_step, rc, spec, n: int, t_plain: float, repeats: int) -> dict:
    tt = rc.copy()
    tt.method = "ttrtc"
    t_tt = median_time(module_step(RemacModule(build_policy(*spec), tt, num_steps=n, total_steps=100)), repeats)
    prefix = torch.randn(1, base.chunk_size, base.action_dim, generator=torch.Generator().manual_seed(0))

    def held():
        base.predict_chunk(obs1, prefix, 2, method="hold", init="noise", num_steps=n)

    times = {}
    with torch.no_grad():
        for mode in ("chunk", "clean", "chunk", "clean"):  # interleaved: the machine's load drifts
            base.config.prefix_time = mode
            times.setdefault(mode, []).append(median_time(held, repeats))
    base.config.prefix_time = "chunk"
    chunk, clean = min(times["chunk"]), min(times["clean"])
    return {"ttrtc_step_ms": 1e3 * t_tt, "ttrtc_over_lora": t_tt / t_plain,
            "held_latency_ms_b1_chunk_time": 1e3 * chunk, "held_latency_ms_b1_clean_time": 1e3 * clean,
            "clean_time_over_chunk_time": clean / chunk}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recipes", default="act_transfer_cube,flow_transfer_cube,diffusion_transfer_cube,act_insertion")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    rows = []
    for name in args.recipes.split(","):
        r = bench_recipe(name.strip(), args.repeats)
        rows.append(r)
        print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items()}))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
