"""The Kinetix-scale cost plan (issue 27): what the released code's scale costs on this machine.

    python benchmarks/kinetix_costs.py [--level h17_unicycle] [--steps 5] [--ppo-steps-per-s N] [--out FILE]

Measured here: seconds per base step at batch 512 of the released MLP-Mixer (channel 256,
channel hidden 512, token hidden 64, 4 layers, P = 8; ``policy.backbone=mixer``) and of the
pilot's transformer (dim 64, 2 layers), and per finetune step of ``remac.preset=official`` at
batch 512. PPO steps per second are passed in (read off a running ``kinetix train-expert`` log:
it prints them). From these, the CPU-hours of each stage at the released scale (8 experts x
65.5 M PPO steps, ~63 k base and finetune steps at batch 512). Timings are medians; the load
average is printed with them (they mean something only on a quiet machine). Not a test.
"""

from __future__ import annotations

import argparse
import json
import os

import torch
from omegaconf import OmegaConf

from remac_ft.config.presets import preset_keys
from remac_ft.config.schema import RemacConfig
from remac_ft.kinetix.levels import level_file  # noqa: F401  (the extra must be installed)
from remac_ft.policies import FlowConfig, FlowPolicy, ShapeMeta
from remac_ft.remac.module import RemacModule
from remac_ft.training.module import base_loss

from policy_speed import median_time  # noqa: E402  (benchmarks/, the script's own folder)

RELEASED = {"experts": 8, "ppo_steps": 65_536_000, "base_steps": 63_000, "finetune_steps": 63_000, "batch": 512}
POLICIES = {
    "mixer (released)": dict(backbone="mixer", dim=256, num_layers=4, mixer_channel_hidden=512, mixer_token_hidden=64),
    "transformer (pilot)": dict(dim=64, num_layers=2, num_heads=4),
}


def measure(state_dim: int, action_dim: int, repeats: int) -> list[dict]:
    sm = ShapeMeta(state_dim=state_dim, action_dim=action_dim)
    b = RELEASED["batch"]
    batch = {"state": torch.randn(b, state_dim), "actions": torch.randn(b, 8, action_dim),
             "is_pad": torch.zeros(b, 8, dtype=torch.bool), "index": torch.arange(b)}
    rows = []
    for name, kw in POLICIES.items():
        policy = FlowPolicy(FlowConfig(chunk_size=8, num_steps=5, **kw), sm)
        opt = torch.optim.AdamW(policy.parameters(), lr=3e-4)

        def base_step():
            opt.zero_grad()
            base_loss(policy, batch)[0].backward()
            opt.step()

        t_base = median_time(base_step, repeats, warmup=1)
        rcfg = OmegaConf.structured(RemacConfig)
        for k, v in preset_keys("official", "flow").items():
            if k.startswith("remac."):
                OmegaConf.update(rcfg, k[len("remac."):], v, merge=False)
        module = RemacModule(policy, rcfg, num_steps=5, total_steps=RELEASED["finetune_steps"], dataset_size=b)
        fopt = module.configure_optimizers()["optimizer"]

        def ft_step():
            fopt.zero_grad()
            module.compute_losses(batch)[0].backward()
            fopt.step()

        t_ft = median_time(ft_step, repeats, warmup=1)
        rows.append({"policy": name, "parameters": sum(p.numel() for p in policy.parameters()),
                     "base_step_s": round(t_base, 4), "finetune_step_s": round(t_ft, 4),
                     "base_cpu_h": round(t_base * RELEASED["base_steps"] / 3600, 1),
                     "finetune_cpu_h": round(t_ft * RELEASED["finetune_steps"] / 3600, 1)})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--level", default="h17_unicycle")
    ap.add_argument("--state-dim", type=int, default=679, help="the level's symbolic observation size")
    ap.add_argument("--action-dim", type=int, default=6)
    ap.add_argument("--steps", type=int, default=5, help="timed repeats per figure")
    ap.add_argument("--ppo-steps-per-s", type=float, required=True,
                    help="PPO env steps per second, from a train-expert log on this machine")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    load = os.getloadavg()
    rows = measure(a.state_dim, a.action_dim, a.steps)
    expert_h = RELEASED["experts"] * RELEASED["ppo_steps"] / a.ppo_steps_per_s / 3600
    for r in rows:
        print(f"{r['policy']:<20} {r['parameters']:>9,} params  base step (batch 512) {r['base_step_s']:.3f} s -> "
              f"{r['base_cpu_h']} CPU-h for {RELEASED['base_steps']:,} steps; official finetune step "
              f"{r['finetune_step_s']:.3f} s -> {r['finetune_cpu_h']} CPU-h")
    print(f"experts: {RELEASED['experts']} x {RELEASED['ppo_steps']:,} PPO steps at {a.ppo_steps_per_s:.0f} steps/s "
          f"-> {expert_h:,.0f} CPU-h a level")
    print(f"load average at the start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (one torch thread)")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"command": "python benchmarks/kinetix_costs.py " + " ".join(argv or []), "load_average": list(load),
                       "released_scale": RELEASED, "ppo_steps_per_s": a.ppo_steps_per_s,
                       "expert_cpu_h_per_level": round(expert_h, 1), "rows": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
