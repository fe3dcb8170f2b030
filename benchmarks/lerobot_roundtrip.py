"""The check against the real thing: open a dataset remac-ft exported with LeRobot's own
``LeRobotDataset(repo_id, root=DIR)`` and compare frames with the HDF5 originals.

Runs in a separate virtualenv that has ``lerobot`` (built by ``tools/lerobot_venv.sh``;
remac-ft is not imported, the originals are read with h5py), never in CI:

    remac-ft data export format=lerobot path=data/transfer_cube_state out=data/transfer_cube_lerobot
    /work/venv-lerobot-full/bin/python benchmarks/lerobot_roundtrip.py \
        --root data/transfer_cube_lerobot --hdf5 data/transfer_cube_state [--backend pyav]

The other direction: ``--write DIR --episodes N`` records the first N HDF5 episodes with
LeRobot's own writer (``LeRobotDataset.create`` / ``add_frame`` / ``save_episode``), for
remac-ft to read back (``remac-ft data info path=DIR``, ``benchmarks/lerobot_stats.py``).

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
    ap.add_argument("--root", help="the exported v3 dataset (to read)")
    ap.add_argument("--hdf5", required=True, help="the HDF5 episodes it was exported from")
    ap.add_argument("--repo-id", default="local/remac_ft_export")
    ap.add_argument("--frames", type=int, default=12, help="frames to compare, spread over the episodes")
    ap.add_argument("--chunk", type=int, default=16, help="action chunk length P for the padding check")
    ap.add_argument("--backend", default=None, help="LeRobot video backend (torchcodec | pyav)")
    ap.add_argument("--write", default=None, help="write the HDF5 episodes with LeRobot's writer into this dir")
    ap.add_argument("--episodes", type=int, default=3, help="--write: how many episodes")
    args = ap.parse_args()
    if args.write:
        return write_with_lerobot(args)
    if not args.root:
        ap.error("give --root DIR (read) or --write DIR")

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


def write_with_lerobot(args) -> int:
    """Record HDF5 episodes through LeRobot's own dataset writer."""
    import lerobot
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    motors = [f"{s}_{j}" for s in ("left", "right") for j in
              ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper")]
    files = sorted(Path(args.hdf5).glob("episode_*.hdf5"), key=lambda p: int(p.stem.split("_")[-1]))[:args.episodes]
    with h5py.File(files[0], "r") as h:
        features = {k: {"dtype": "float32", "shape": tuple(h[p].shape[1:]),
                        "names": motors if h[p].shape[1] == 14 and "env" not in p else None}
                    for k, p in FIELDS.items() if p in h}
        cams = list(h["observations/images"]) if "observations/images" in h else []
        for c in cams:
            features[f"observation.images.{c}"] = {"dtype": "video", "shape": tuple(h[f"observations/images/{c}"].shape[1:]),
                                                   "names": ["height", "width", "channels"]}
        task = str(h.attrs.get("task", "transfer_cube"))
    text = {"transfer_cube": "Pick up the cube with the right arm and transfer it to the left arm."}.get(task, task)
    t0 = time.time()
    ds = LeRobotDataset.create(args.repo_id, fps=50, root=args.write, robot_type="aloha", features=features,
                               use_videos=bool(cams))
    for f in files:
        with h5py.File(f, "r") as h:
            arrays = {k: h[p][()].astype(np.float32) for k, p in FIELDS.items() if p in h}
            imgs = {c: h[f"observations/images/{c}"][()] for c in cams}
        for t in range(len(arrays["action"])):
            frame = {k: v[t] for k, v in arrays.items()}
            frame.update({f"observation.images.{c}": v[t] for c, v in imgs.items()})
            frame["task"] = text
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    print(f"lerobot {lerobot.__version__}: wrote {len(files)} episodes ({ds.num_frames} frames, cameras {cams}) "
          f"with LeRobotDataset.create/add_frame/save_episode in {time.time() - t0:.1f} s -> {args.write}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
