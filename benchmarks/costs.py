"""Costs of the methods: training step, finetune wall time and inference latency (a script, not a test).

    python benchmarks/costs.py --out benchmarks/results/costs.json             # issue 13's comparison
    python benchmarks/costs.py --section recipes --out benchmarks/results/costs.json  # the older per-recipe costs

``--section comparison`` (the default; ``benchmarks/method_costs.py``): for every method of
issue 13's comparison on the delay-sensitive flow recipe (naive / te / bid / rtc on the base,
lora, ttrtc, remac = paper, remac_best, remac_best+rtc), the real ``RemacModule`` step
relative to a plain LoRA step, the finetune wall times the comparison's runs recorded
(``--runs``), and one harness query's latency at batch 1 relative to the base's naive query;
and ``predict_chunk`` with the prefix held, chunk time vs clean time, at three recipe sizes.
Rows go to the file's ``rows`` (plus ``training``, ``sampler``), with the top-level
``command``.

``--section recipes``: for every recipe with a base at ``runs/<recipe>/base``, the recorded
wall times (base pretraining; each finetuned variant of ``studies/remac_study.yaml`` under
``runs/bench/<recipe>/``) and the median time per chunk at batch 1 of the base (naive), the
merged REMAC model (naive, and with the prefix held) and RTC on the base; written to the
file's ``recipes`` (the two sections share one file; writing one keeps the other).
"""

from __future__ import annotations

import argparse
import json
import shlex
import statistics
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_throughput import chunk_latency  # noqa: E402  (same directory)

ROOT = Path(__file__).resolve().parents[1]
VARIANT_OVERRIDES = ("data.strategies=ref", "data.dir=data/ds_moving_ref")  # the calibrated variant (issue 12)


def recipe_costs(recipes: str, repeats: int) -> dict:
    from remac_ft.policies.runner import PolicyRunner
    from remac_ft.runs import load_run

    torch.manual_seed(0)
    res = {}
    for recipe in recipes.split(","):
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
            print(f"{recipe}: no REMAC finetune at {variant} (remac-ft study run remac_study), skipped")
            continue
        run = load_run(str(variant))
        task = run.task["name"]
        base_runner = PolicyRunner(*run.base)
        hs = (run.recipe or {}).get("eval", {}).get("horizons")
        h = int(hs[0]) if isinstance(hs, list) and hs else base_runner.chunk_size // 2
        d = min(2, base_runner.chunk_size - h)
        base_lat = chunk_latency(base_runner, task, h, d, repeats)
        merged_lat = chunk_latency(PolicyRunner(*run.remac), task, h, d, repeats)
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
    return res


def comparison_costs(a) -> dict:
    import method_costs as mc

    overrides = VARIANT_OVERRIDES
    runs = (ROOT / a.runs if not Path(a.runs).is_absolute() else Path(a.runs)) if a.runs else None
    cfg = mc.recipe_config(a.recipe, overrides)
    base_dir = str(ROOT / a.base) if a.base and not Path(a.base).is_absolute() else a.base
    print(f"training steps: {a.recipe}, {a.train_rounds} rounds x {a.train_steps} steps x {len(mc.PROGRESS)} "
          f"schedule points per finetune, interleaved", flush=True)
    train, modules = mc.training_costs(a.recipe, overrides, base_dir, a.train_rounds, a.train_steps)
    merged = mc.merged_policies(a.recipe, overrides, modules, runs)
    base, stats = mc.fresh_policy(cfg, base_dir)
    p = base.chunk_size
    h, d = a.h, a.d
    if not 0 < h <= p - d:
        raise SystemExit(f"--h {h} --d {d}: need 0 < h <= P - d = {p - d}")
    print(f"latency: batch 1, h = {h}, d = {d}, {a.rounds} interleaved rounds", flush=True)
    lat = mc.latency_costs(base, stats, merged, cfg, h, d, a.rounds)
    walls = mc.finetune_wall_times(runs)
    lora_ms = train["lora"]["mean"]
    rows = []
    for method, (ft, harness, init) in mc.METHODS.items():
        w, c = lat[method]
        seeds = walls.get(ft, {}) if ft else {}
        notes = [f"harness method {harness!r}"]
        if ft:
            notes.append(f"finetune {ft!r} ({' '.join(mc.FINETUNES[ft])}); merged model: {merged[ft][1]}")
            notes.append(f"prefix-held start sampling.init={init}" if harness in ("remac", "ttrtc") else "RTC guidance")
            if getattr(merged[ft][0].config, "prefix_time", "chunk") == "clean" and harness != "remac+rtc":
                notes.append("held rows at the clean time (per-token time, two-time form)")
        else:
            notes.append("the base")
        rows.append({
            "method": method, "policy": str(cfg.policy.type), "task": str(cfg.task.name), "variant": "moving_ref",
            "d": d, "h": h,
            "train_step_ms": train[ft]["mean"] if ft else None,
            "train_step_over_lora": train[ft]["mean"] / lora_ms if ft else None,
            "train_step_ms_by_progress": {k: v for k, v in train[ft].items() if k not in ("mean", "steps_timed")} if ft else None,
            "finetune_wall_time_s": statistics.mean(seeds.values()) if seeds else None,
            "finetune_wall_time_s_by_seed": seeds or None,
            "latency_ms_batch1": w, "latency_over_base": w / lat["naive"][0],
            "latency_cpu_ms_batch1": c, "latency_cpu_over_base": c / lat["naive"][1],
            "notes": "; ".join(notes),
        })
    sampler = []
    for recipe in a.sampler_recipes.split(","):
        print(f"sampler: {recipe}, {a.sampler_rounds} interleaved rounds", flush=True)
        sampler.append(mc.sampler_costs(recipe.strip(), a.sampler_rounds))
    return {"rows": rows, "training": train, "sampler": sampler,
            "settings": {"recipe": a.recipe, "overrides": list(overrides), "base": a.base, "runs": a.runs,
                         "torch_threads": torch.get_num_threads(), "h": h, "d": d, "rounds": a.rounds,
                         "train_rounds": a.train_rounds, "train_steps": a.train_steps,
                         "progress_points": list(mc.PROGRESS)}}


def _f(v, fmt: str) -> str:
    return "-".rjust(int(fmt.split(".")[0])) if v is None else format(v, fmt)


def print_comparison(res: dict) -> None:
    print(f"\n{'method':16s} {'step ms':>8s} {'x LoRA':>7s} {'finetune s':>10s} {'latency ms':>10s} {'x base':>7s} "
          f"{'cpu ms':>7s} {'x base':>7s}")
    for r in res["rows"]:
        print(f"{r['method']:16s} {_f(r['train_step_ms'], '8.1f')} {_f(r['train_step_over_lora'], '7.2f')} "
              f"{_f(r['finetune_wall_time_s'], '10.0f')} {r['latency_ms_batch1']:10.2f} {r['latency_over_base']:7.3f} "
              f"{r['latency_cpu_ms_batch1']:7.2f} {r['latency_cpu_over_base']:7.3f}")
    print("\nsampler, batch 1, prefix held (d = 2), ms (CPU ms); ratios of CPU time")
    print(f"{'recipe':24s} {'naive':>6s} {'chunk':>6s} {'chunk+pre':>9s} {'clean':>6s} {'general':>7s} "
          f"{'clean/chunk':>11s} {'clean/chunk+pre':>15s} {'general/chunk':>13s} {'max diff':>8s}")
    for s in res["sampler"]:
        print(f"{s['recipe']:24s} {s['naive_cpu_ms']:6.2f} {s['chunk_cpu_ms']:6.2f} {s['chunk_precomputed_cpu_ms']:9.2f} "
              f"{s['clean_cpu_ms']:6.2f} {s['clean_general_cpu_ms']:7.2f} {s['clean_over_chunk_cpu']:11.3f} "
              f"{s['clean_over_chunk_precomputed_cpu']:15.3f} {s['clean_general_over_chunk_cpu']:13.3f} "
              f"{s['max_abs_diff_clean_vs_general']:8.1e}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--section", choices=("comparison", "recipes"), default="comparison")
    ap.add_argument("--out", help="write the figures to this JSON file (the other section's are kept)")
    ap.add_argument("--recipes", default="act_transfer_cube,act_insertion,flow_transfer_cube,diffusion_transfer_cube",
                    help="recipes section: the recipes")
    ap.add_argument("--repeats", type=int, default=20, help="recipes section: timed calls per latency")
    ap.add_argument("--recipe", default="flow_transfer_cube_dyn", help="comparison: the recipe")
    ap.add_argument("--base", help="comparison: the base policy directory (default: fresh recipe-sized weights)")
    ap.add_argument("--runs", default="runs/mc/moving_ref",
                    help="comparison: the finetunes <name>_s<seed>/{remac,ttrtc} (wall times; merged models of seed 0)")
    ap.add_argument("--h", type=int, default=4)
    ap.add_argument("--d", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=400, help="comparison: interleaved latency rounds")
    ap.add_argument("--train-rounds", type=int, default=5)
    ap.add_argument("--train-steps", type=int, default=10, help="steps per finetune, schedule point and round")
    ap.add_argument("--sampler-recipes", default="flow_transfer_cube_dyn,flow_transfer_cube,diffusion_transfer_cube")
    ap.add_argument("--sampler-rounds", type=int, default=300)
    a = ap.parse_args(argv)
    from remac_ft.execution.report import write_json

    torch.set_num_threads(1)
    command = "python benchmarks/costs.py " + " ".join(shlex.quote(x) for x in (sys.argv[1:] if argv is None else argv))
    if a.section == "recipes":
        part = {"recipes": recipe_costs(a.recipes, a.repeats), "recipes_command": command}
    else:
        part = comparison_costs(a)
        part["command"] = command
        print_comparison(part)
    if a.out:
        out = Path(a.out)
        old = json.loads(out.read_text()) if out.exists() else {}
        if old and "rows" not in old and "recipes" not in old:  # the file before the comparison section
            old = {"recipes": old}
        write_json(out, {**old, **part})
    return 0


if __name__ == "__main__":
    sys.exit(main())
