"""The check against the real thing: open a dataset remac-ft exported with LeRobot's own
``LeRobotDataset(repo_id, root=DIR)`` and compare frames with the HDF5 originals.

Runs in a separate virtualenv that has ``lerobot`` (built by ``tools/lerobot_venv.sh``;
remac-ft is not imported, the originals are read with h5py), never in CI:

    remac-ft data export format=lerobot path=data/transfer_cube_state out=data/transfer_cube_lerobot
    /work/venv-lerobot/bin/python benchmarks/lerobot_roundtrip.py \
        --root data/transfer_cube_lerobot --hdf5 data/transfer_cube_state [--backend pyav]

Prints, per sampled frame, the largest difference of each feature from the HDF5 original
(states and actions must be exactly equal; camera frames within the codec's error), and
checks that LeRobot's action chunks (``delta_timestamps``) pad at the same episode ends
as remac-ft's.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import h5py
import numpy as np

FIELDS = {"observation.state": "observations/qpos", "observation.velocity": "observations/qvel",
          "observation.environment_state": "observations/env_state", "action": "action"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", required=True, help="the exported v3 dataset")
    ap.add_argument("--hdf5", required=True, help="the HDF5 episodes it was exported from")
    ap.add_argument("--repo-id", default="local/remac_ft_export")
    ap.add_argument("--frames", type=int, default=12, help="frames to compare, spread over the episodes")
    ap.add_argument("--chunk", type=int, default=16, help="action chunk length P for the padding check")
    ap.add_argument("--backend", default=None, help="LeRobot video backend (torchcodec | pyav)")
    args = ap.parse_args()

    import lerobot
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    t0 = time.time()
    kw = {"video_backend": args.backend} if args.backend else {}
    ds = LeRobotDataset(args.repo_id, root=args.root, **kw)
    print(f"lerobot {lerobot.__version__}, torch {torch.__version__}: LeRobotDataset opened {args.root} "
          f"in {time.time() - t0:.1f} s: {ds.num_episodes} episodes, {ds.num_frames} frames, {ds.fps} fps, "
          f"codebase {ds.meta.info['codebase_version']}")
    print(f"features: {sorted(ds.features)}")
    print(f"camera keys: {ds.meta.camera_keys}; tasks: {list(ds.meta.tasks.index)}")
    print(f"stats of action: mean[:3] {np.asarray(ds.meta.stats['action']['mean'])[:3]}")

    files = sorted(Path(args.hdf5).glob("episode_*.hdf5"), key=lambda p: int(p.stem.split("_")[-1]))
    eps = ds.meta.episodes
    rng = np.random.default_rng(0)
    picks = [(int(e), int(f)) for e, f in zip(rng.integers(0, ds.num_episodes, args.frames),
                                                rng.integers(0, 10**6, args.frames))]
    worst: dict[str, float] = {}
    failures = []
    for e, f in picks:
        start, n = int(eps[e]["dataset_from_index"]), int(eps[e]["length"])
        f = f % n
        if len(picks) > 2 and (e, f) == picks[0]:
            f = n - 1  # one frame at an episode end
        item = ds[start + f]
        assert int(item["episode_index"]) == e and int(item["frame_index"]) == f
        with h5py.File(files[e], "r") as h:
            for key, path in FIELDS.items():
                if key not in item or path not in h:
                    continue
                d = float(np.abs(item[key].numpy() - h[path][f].astype(np.float32)).max())
                worst[key] = max(worst.get(key, 0.0), d)
                if d != 0.0:
                    failures.append(f"{key} episode {e} frame {f}: max |diff| {d}")
            for cam in ds.meta.camera_keys:
                ref = h[f"observations/images/{cam.split('.')[-1]}"][f].astype(np.float32)
                got = item[cam].permute(1, 2, 0).numpy() * 255.0  # (C, H, W) in [0, 1]
                mae = float(np.abs(got - ref).mean())
                worst[cam + " (mean abs, 0-255)"] = max(worst.get(cam + " (mean abs, 0-255)", 0.0), mae)
                if mae > 6.0:
                    failures.append(f"{cam} episode {e} frame {f}: mean |diff| {mae:.2f} of 255")
    for k, v in worst.items():
        print(f"largest difference over {len(picks)} frames: {k:<44} {v:.6g}")

    # action chunks: LeRobot's padding flags against remac-ft's rule (pad past the episode end)
    P = args.chunk
    chunked = LeRobotDataset(args.repo_id, root=args.root, delta_timestamps={"action": [i / ds.fps for i in range(P)]},
                             **kw)
    e = ds.num_episodes - 1
    start, n = int(eps[e]["dataset_from_index"]), int(eps[e]["length"])
    for f in (0, n - P, n - 3, n - 1):
        item = chunked[start + f]
        pad = item["action_is_pad"].numpy().tolist()
        want = [f + i >= n for i in range(P)]
        ok = pad == want
        with h5py.File(files[e], "r") as h:
            acts = h["action"][()].astype(np.float32)
        ref = acts[np.minimum(np.arange(f, f + P), n - 1)]
        exact = bool(np.array_equal(item["action"].numpy(), ref))
        print(f"chunk at episode {e} frame {f}: {sum(pad)} padded steps (remac-ft: {sum(want)}), "
              f"flags {'match' if ok else 'DIFFER'}, actions {'equal' if exact else 'DIFFER'} (last repeated)")
        if not ok or not exact:
            failures.append(f"chunk at frame {f}")
    print(json.dumps({"frames_compared": len(picks), "worst": worst, "failures": failures}))
    print("OK" if not failures else f"FAILED: {len(failures)} mismatches")
    return 0 if not failures else 1


if __name__ == "__main__":
    sys.exit(main())
