"""Same data, two formats: the statistics a recipe trains with, from HDF5 episodes and from
their LeRobot v3 export, and (optionally) the statistics saved in trained checkpoints.

    remac-ft data export format=lerobot path=data/transfer_cube_state out=data/transfer_cube_lerobot
    remac-ft pretrain recipe=flow_transfer_cube data.dir=data/transfer_cube_lerobot run_dir=runs/flow_tc_lerobot
    python benchmarks/lerobot_stats.py --recipe flow_transfer_cube --hdf5 data/transfer_cube_state \
        --v3 data/transfer_cube_lerobot --ckpt runs/flow_transfer_cube/base runs/flow_tc_lerobot/base

Prints the split, the sha256 of the normalization statistics and of all states/actions for
each format, the largest difference between them, and each checkpoint's statistics digest.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from safetensors.torch import load_file

from remac_ft.config.loader import load_config
from remac_ft.data.summary import split_statistics, stats_digest
from remac_ft.policies.normalize import KEYS


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--recipe", default="flow_transfer_cube")
    ap.add_argument("--hdf5", required=True)
    ap.add_argument("--v3", required=True)
    ap.add_argument("--ckpt", nargs="*", default=[], help="checkpoint directories holding stats.safetensors")
    args = ap.parse_args()
    cfg = load_config([f"recipe={args.recipe}"])
    out = {}
    for name, d in (("hdf5", args.hdf5), ("lerobot", args.v3)):
        t0 = time.time()
        out[name] = s = split_statistics(d, cfg.task.obs, name, cfg.task.name, float(cfg.data.val_fraction),
                                         int(cfg.data.split_seed), tuple(cfg.task.cameras))
        print(f"{name:<8} {d}: {s['episodes']} episodes, {len(s['train'])} train / {len(s['val'])} val "
              f"(val {s['val']}), stats sha256 {stats_digest(s['stats'])[:16]}, data sha256 {s['raw_digest'][:16]} "
              f"({time.time() - t0:.1f} s)")
    a, b = out["hdf5"], out["lerobot"]
    diff = max(float((a["stats"][k] - b["stats"][k]).abs().max()) for k in KEYS)
    has_seeds = any(x >= 0 for x in b["seeds"])  # a dataset LeRobot wrote has no remac-ft seeds
    same = diff == 0.0 and a["train"] == b["train"] and a["raw_digest"] == b["raw_digest"] and (
        a["seeds"] == b["seeds"] or not has_seeds)
    print(f"largest statistics difference {diff:g}; split, data{' and seeds' if has_seeds else ''} "
          f"{'identical' if same else 'DIFFER'}{'' if has_seeds else ' (the v3 dataset carries no seeds)'}")
    for c in args.ckpt:
        st = load_file(f"{c}/stats.safetensors")
        d = max(float(np.abs(st[k].numpy() - a["stats"][k].numpy()).max()) for k in KEYS)
        print(f"checkpoint {c}: stats sha256 {stats_digest(st)[:16]}, largest difference from the HDF5 split's {d:g}")
        same = same and d == 0.0
    print("SAME" if same else "DIFFERENT")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
