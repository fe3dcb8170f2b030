"""REMAC's costs on the trained runs: finetune vs base training time, and inference latency
of the base, the merged REMAC model and RTC (a script, not a test).

    python benchmarks/costs.py --out benchmarks/results/costs.json

For every recipe with a base at ``runs/<recipe>/base`` it reads the recorded wall times
(base pretraining; each finetuned variant of ``benchmarks/remac_study.py`` under
``runs/bench/<recipe>/``) and measures, at batch 1 with one torch thread, the median time
per chunk of: the base (naive sampling), the merged REMAC model (naive, and with the prefix
held), and RTC on the base (flow and diffusion only). Merged REMAC and the base have the same
architecture, so their latency ratio should be 1 up to timing noise.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_throughput import chunk_latency  # noqa: E402  (same directory)

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--recipes", default="act_transfer_cube,act_insertion,flow_transfer_cube,diffusion_transfer_cube")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--out", help="write the figures to this JSON file")
    a = ap.parse_args(argv)
    from remac_ft.execution.report import write_json
    from remac_ft.policies.runner import PolicyRunner
    from remac_ft.runs import load_run

    torch.set_num_threads(1)
    torch.manual_seed(0)
    res = {}
    for recipe in a.recipes.split(","):
        base = ROOT / "runs" / recipe / "base"
        if not (base / "config.json").exists():
            print(f"{recipe}: no base at {base}, skipped")
            continue
        stats = json.loads((base / "config.json").read_text()).get("train_stats", {})
        entry = {"base_pretrain_wall_time_s": stats.get("wall_time_s"), "base_pretrain_steps": stats.get("steps"),
                 "finetunes": {}}
        for cfg in sorted((ROOT / "runs" / "bench" / recipe).glob("*/remac/config.json")):
            m = json.loads(cfg.read_text()).get("metrics", {})
            entry["finetunes"][cfg.parent.parent.name] = {k: m.get(k) for k in (
                "wall_time_s", "steps", "samples_per_s", "trainable_fraction")}
        variant = ROOT / "runs" / "bench" / recipe / "remac_s0"
        if not (variant / "remac" / "config.json").exists():
            print(f"{recipe}: no REMAC finetune at {variant} (python benchmarks/remac_study.py), skipped")
            continue
        run = load_run(str(variant))
        task = run.task["name"]
        base_runner = PolicyRunner(*run.base)
        hs = (run.recipe or {}).get("eval", {}).get("horizons")
        h = int(hs[0]) if isinstance(hs, list) and hs else base_runner.chunk_size // 2
        d = min(2, base_runner.chunk_size - h)
        base_lat = chunk_latency(base_runner, task, h, d, a.repeats)
        merged_lat = chunk_latency(PolicyRunner(*run.remac), task, h, d, a.repeats)
        entry["latency_ms_batch1"] = {"h": h, "d": d, "base": base_lat["naive"],
                                      "merged_remac": merged_lat["naive"],
                                      "merged_remac_hold": merged_lat["remac(hold)"],
                                      "rtc_on_base": base_lat.get("rtc")}
        entry["merged_over_base_latency"] = merged_lat["naive"] / base_lat["naive"]
        res[recipe] = entry
        lat = entry["latency_ms_batch1"]
        ft = entry["finetunes"].get("remac_s0", {}).get("wall_time_s")
        rtc = "-" if lat["rtc_on_base"] is None else f"{lat['rtc_on_base']:.2f}"
        print(f"{recipe}: pretrain {entry['base_pretrain_wall_time_s']} s, REMAC finetune {ft} s; latency base "
              f"{lat['base']:.2f} ms, merged {lat['merged_remac']:.2f} ms (hold {lat['merged_remac_hold']:.2f}), "
              f"RTC {rtc} ms")
    if a.out:
        write_json(Path(a.out), res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
