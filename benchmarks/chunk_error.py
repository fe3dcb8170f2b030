"""Offline chunk error of saved policies: what a finetune changed, without the simulator.

For each run directory's ``base/`` and ``merged/`` checkpoints: the l1 error (summed over
the action dimensions, normalized units) of the chunk rows >= d on the dataset's validation
episodes, with the ground-truth prefix given for rows < d ("hold"; d = 0: no prefix).

    python benchmarks/chunk_error.py runs/example_custom_policy \
        --policy-module examples/custom_policy.py --data data/transfer_cube_state
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from remac_ft.checkpoint import load_policy
from remac_ft.data.dataset import ChunkDataModule, batch_obs
from remac_ft.policies.base import delay_mask
from remac_ft.policies.registry import import_policy_module


@torch.no_grad()
def chunk_error(policy, dm: ChunkDataModule, d: int) -> float:
    total, count = 0.0, 0.0
    for batch in dm.val_dataloader():
        obs, a = batch_obs(batch), batch["actions"]
        m = delay_mask(d, policy.chunk_size, a.shape[0]) * (~batch["is_pad"]).float()
        out = policy.predict_chunk(obs, a if d else None, d, method="hold" if d else "none")
        total += float(((out - a).abs().sum(-1) * m).sum())
        count += float(m.sum())
    return total / count


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--data", default="data/transfer_cube_state")
    ap.add_argument("--obs", default="state")
    ap.add_argument("--delays", default="0,2,4")
    ap.add_argument("--policy-module", default=None, help="a module or .py file that registers the policy")
    args = ap.parse_args()
    if args.policy_module:
        import_policy_module(args.policy_module)
    delays = [int(d) for d in args.delays.split(",")]
    rows = []
    for run in args.runs:
        for name in ("base", "merged"):
            policy, stats, _ = load_policy(Path(run) / name)
            dm = ChunkDataModule(args.data, args.obs, policy.chunk_size, 512, stats=stats)
            errs = {f"d={d}": round(chunk_error(policy, dm, d), 3) for d in delays}
            rows.append({"run": run, "policy": name, **errs})
            print(json.dumps(rows[-1]))


if __name__ == "__main__":
    main()
