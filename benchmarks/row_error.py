"""Where on the chunk a finetune moved the policy at d = 0 (issue 13): per-row error of sampled chunks.

    python benchmarks/row_error.py runs/mc/moving_ref_diffusion/{lora,best_anneal,best,best_anneal_nocurr}_s0
    python benchmarks/row_error.py RUN [RUN ...] --out benchmarks/results/row_error_diffusion.json

At d = 0 nothing is held, so a finetune that loses success there against its base has changed
the chunk it samples; REMAC's masked loss trains row i only when d <= i, so a loss there should
sit in the first rows. For each run (a ``<run>/base`` with a ``remac`` or ``ttrtc`` finetune),
on the validation episodes of the run's own recipe (its split), this samples the base and the
merged finetune from the *same* noise (d = 0, no prefix, the recipe's sampling steps) and
reports per chunk row, in normalized action units:

* ``mse_demo``: the squared error of the sampled row against the demonstration (padding left out);
* ``drift``: the squared difference between the finetune's row and the base's row.

The evaluation success is what counts; this says *where* the finetune's change sits, without
simulation (seconds on a CPU). Results: one row per (run, chunk row). ``benchmarks/chunk_error.py``
is the coarser sibling: one l1 error over rows >= d per saved checkpoint (``base/``, ``merged/``),
each sampled from its own noise, so it cannot tell a finetune's drift from sampling spread.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _datamodule(run):
    from omegaconf import OmegaConf

    from remac_ft.training.pretrain import make_datamodule

    if run.recipe is None:
        raise SystemExit(f"{run.path}: no recipe.yaml next to its checkpoint; cannot rebuild its data split")
    cfg = OmegaConf.create(run.recipe)
    policy, stats = run.base
    return make_datamodule(cfg, cfg.pretrain, stats=stats, chunk_size=policy.chunk_size), cfg


def row_errors(run_dir: Path, batch: int = 256, seed: int = 0) -> list[dict]:
    import torch

    from remac_ft.data.dataset import batch_obs
    from remac_ft.runs import load_run

    run = load_run(run_dir)
    finetuned = run.remac or run.ttrtc
    if run.base is None or finetuned is None:
        raise SystemExit(f"{run_dir}: needs a base and a finetune (remac/ or ttrtc/) to compare")
    dm, cfg = _datamodule(run)
    if dm.val_set is None:
        raise SystemExit(f"{run_dir}: its recipe has no validation episodes (data.val_fraction=0)")
    steps = int(cfg.sampling.num_steps)
    base, ft = run.base[0].eval(), finetuned[0].eval()
    P = base.chunk_size
    sums = {k: torch.zeros(P) for k in ("base_mse", "ft_mse", "drift")}
    count = torch.zeros(P)
    loader = torch.utils.data.DataLoader(dm.val_set, batch_size=batch, shuffle=False)
    with torch.no_grad():
        for i, b in enumerate(loader):
            obs, target, valid = batch_obs(b), b["actions"], (~b["is_pad"]).float()
            out = {}
            for name, pol in (("base", base), ("ft", ft)):
                g = torch.Generator().manual_seed(seed * 100003 + i)  # the same noise for both
                out[name] = pol.predict_chunk(obs, None, 0, method="none", num_steps=steps, generator=g)
            for name in ("base", "ft"):
                sums[f"{name}_mse"] += (((out[name] - target) ** 2).mean(-1) * valid).sum(0)
            sums["drift"] += (((out["ft"] - out["base"]) ** 2).mean(-1) * valid).sum(0)
            count += valid.sum(0)
    rows = []
    for r in range(P):
        n = max(1.0, float(count[r]))
        rows.append({"run": str(run_dir.relative_to(ROOT) if run_dir.is_relative_to(ROOT) else run_dir),
                     "row": r, "samples": int(count[r]), "mse_demo_base": float(sums["base_mse"][r]) / n,
                     "mse_demo_finetune": float(sums["ft_mse"][r]) / n, "drift": float(sums["drift"][r]) / n})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run directories (<run>/base and <run>/remac or ttrtc)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the sampling noise")
    ap.add_argument("--out", type=Path, help="write the rows here (JSON) as well")
    a = ap.parse_args(argv)
    missing = [str(r) for r in a.runs if not (r / "base").exists()]
    if missing:
        print(f"not run directories (no base/): {', '.join(missing)}; pass <run> with base/ and remac/ inside",
              file=sys.stderr)
        return 2
    rows = []
    for r in a.runs:
        rows += row_errors(r.resolve(), seed=a.seed)
    P = max(x["row"] for x in rows) + 1
    print("| run | " + " | ".join(f"row {i}" for i in range(P)) + " |")
    print("|---|" + "---|" * P)
    for run in dict.fromkeys(x["run"] for x in rows):
        mine = [x for x in rows if x["run"] == run]
        print(f"| {run} base mse vs demo | " + " | ".join(f"{x['mse_demo_base']:.2e}" for x in mine) + " |")
        print(f"| {run} drift | " + " | ".join(f"{x['drift']:.2e}" for x in mine) + " |")
        print(f"| {run} finetune - base (mse vs demo) | "
              + " | ".join(f"{x['mse_demo_finetune'] - x['mse_demo_base']:+.2e}" for x in mine) + " |")
    if a.out:
        from remac_ft.execution.report import write_json

        write_json(a.out, {"command": "python benchmarks/row_error.py " + " ".join(str(r) for r in a.runs),
                           "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
