"""What the delay-gated adapter (remac.preset=official) costs at inference, batch 1, one thread.

    python benchmarks/gate_latency.py [--recipes flow_transfer_cube_dyn,act_transfer_cube] [--out FILE]

For each recipe's policy (fresh weights; latency does not depend on them) it times one
prefix-held chunk (d = 2) of: the base, the gated adapter as training runs it (peft layers
plus the gate's hooks), the same folded per row as evaluation and `serve` run it
(`remac_ft/remac/fused.py`, equal outputs), and the merged-ungated checkpoint `remac-ft merge`
writes (the base's cost, not equal with a held prefix). Medians of repeated runs; the load
average is printed with them, since the figures only mean something on a quiet machine.
Not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import torch
from omegaconf import OmegaConf

from remac_ft.config.loader import load_config
from remac_ft.envs.factory import action_dim as task_action_dim
from remac_ft.envs.factory import state_dim as task_state_dim
from remac_ft.policies.base import ShapeMeta
from remac_ft.policies.registry import build_policy
from remac_ft.remac.fused import fuse_gated
from remac_ft.remac.gate import merge_ungated
from remac_ft.remac.module import RemacModule


def interleaved_ms(fns, repeats: int = 30, block: int = 5) -> list[float]:
    """The median ms of each of ``fns``, timed in rounds of ``block`` calls of each (the first
    of a block not counted: it runs with the last model's weights in the cache): the machine's
    speed drifts between seconds, and a server runs one model at a time."""
    times = [[] for _ in fns]
    for _ in range(max(1, -(-repeats // (block - 1)))):
        for fn, ts in zip(fns, times):
            for k in range(block):
                t = time.perf_counter()
                fn()
                if k:
                    ts.append(time.perf_counter() - t)
    return [1000 * statistics.median(ts) for ts in times]


@torch.no_grad()
def measure(recipe: str, repeats: int) -> dict:
    cfg = load_config([f"recipe={recipe}", "remac.preset=official"], command="fit")
    sm = ShapeMeta(state_dim=task_state_dim(cfg.task.name, cfg.task.obs), action_dim=task_action_dim(cfg.task.name))
    pcfg = OmegaConf.to_container(cfg.policy, resolve=True)
    ptype = pcfg.pop("type")
    base = build_policy(ptype, pcfg, sm).eval()
    def adapted():
        torch.manual_seed(0)
        m = RemacModule(build_policy(ptype, pcfg, sm), cfg.remac, num_steps=int(cfg.sampling.num_steps))
        m.policy.load_state_dict(base.state_dict(), strict=False)
        return m

    module = adapted()
    gated = module.policy.eval()
    obs = {"state": torch.randn(1, sm.state_dim)}
    prefix = torch.randn(1, base.chunk_size, base.action_dim)
    n = int(cfg.sampling.num_steps)
    run = lambda p: (lambda: p.predict_chunk(obs, prefix, 2, method="hold", num_steps=n))  # noqa: E731
    other = adapted()
    fused = fuse_gated(other.peft, other.gate)
    third = adapted()  # merge_ungated and fuse_gated consume the module they fold
    merged = merge_ungated(third.peft, third.gate).eval()
    # interleaved in blocks (interleaved_ms): this machine's speed drifts between seconds
    t_base, t_gated, t_fused, t_merged = interleaved_ms([run(base), run(gated), run(fused), run(merged)], repeats)
    return {"recipe": recipe, "policy": cfg.policy.type, "base_ms": round(t_base, 3), "gated_ms": round(t_gated, 3),
            "fused_ms": round(t_fused, 3), "merged_ungated_ms": round(t_merged, 3),
            "gated_over_base": round(t_gated / t_base, 3), "fused_over_base": round(t_fused / t_base, 3),
            "merged_over_base": round(t_merged / t_base, 3)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recipes", default="flow_transfer_cube_dyn,act_transfer_cube")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    load = os.getloadavg()
    rows = [measure(r, a.repeats) for r in a.recipes.split(",")]
    for r in rows:
        print(f"{r['recipe']:<26} base {r['base_ms']:7.2f} ms  gated {r['gated_ms']:7.2f} ms "
              f"({r['gated_over_base']:.2f}x)  fused {r['fused_ms']:7.2f} ms ({r['fused_over_base']:.2f}x)  "
              f"merged-ungated {r['merged_ungated_ms']:7.2f} ms "
              f"({r['merged_over_base']:.2f}x)")
    print(f"load average at the start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"command": "python benchmarks/gate_latency.py " + " ".join(sys.argv[1:] if argv is None else argv),
                       "load_average": list(load), "rows": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
