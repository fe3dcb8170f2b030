"""Simulator and demonstration figures on this machine (issue: foundation).

    python benchmarks/env_speed.py [--seeds 50] [--out benchmarks/results/env_speed.json]

Prints
* render time per 120x160 frame, fast settings (no shadows, offsamples 0) vs MuJoCo's defaults;
* physics control steps per second (50 Hz steps, 10 MuJoCo substeps each) for one
  environment and for 16 stepped in lockstep across 2 worker processes;
* scripted success over ``--seeds`` seeds per task: the end-effector rollout, and the
  joint-space replay that the datasets keep;
* the wall time to generate 50 state-mode episodes of each task (``remac_ft.data.generate``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from remac_ft.data.generate import GenerateSpec, generate, record_episode  # noqa: E402
from remac_ft.envs.aloha import AlohaEnv  # noqa: E402
from remac_ft.envs.vector import VectorAlohaEnv  # noqa: E402
from remac_ft.seeds import data_seed  # noqa: E402


def render_ms(fast: bool, frames: int = 100) -> float:
    env = AlohaEnv("transfer_cube", "pixels", cameras=("top",), image_size=(120, 160))
    if not fast:  # undo the fast settings on a fresh physics (before its first render)
        from dm_control import mujoco
        from gym_aloha.constants import ASSETS_DIR

        phys = mujoco.Physics.from_xml_path(str(ASSETS_DIR / env.spec.xml))
    else:
        phys = env.physics
    phys.render(120, 160, camera_id="top")
    t = time.perf_counter()
    for _ in range(frames):
        phys.render(120, 160, camera_id="top")
    return 1e3 * (time.perf_counter() - t) / frames


def steps_per_s_single(steps: int = 800) -> float:
    env = AlohaEnv("transfer_cube")
    obs, _ = env.reset(seed=0)
    a = obs["qpos"].copy()
    t = time.perf_counter()
    for _ in range(steps):
        env.step(a)
    return steps / (time.perf_counter() - t)


def steps_per_s_lockstep(n: int = 16, workers: int = 2, steps: int = 200) -> float:
    with VectorAlohaEnv(n, workers=workers) as venv:
        obs = venv.reset(list(range(n)))
        a = obs["state"][:, :14].copy()
        venv.step(a)
        t = time.perf_counter()
        for _ in range(steps):
            venv.step(a)
        return n * steps / (time.perf_counter() - t)


def scripted_success(task: str, seeds: int) -> dict:
    spec = GenerateSpec(task=task)
    ee = replay = 0
    for k in range(seeds):
        _, ee_max, replay_max = record_episode(spec, data_seed(0, k))
        ee += ee_max >= 4
        replay += replay_max >= 4
    return {"seeds": seeds, "scripted_ee_success": ee / seeds, "joint_replay_success": replay / seeds}


def generate_time(task: str, episodes: int = 50) -> dict:
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        m = generate(GenerateSpec(task=task, episodes=episodes, seed=0, workers=2), Path(d) / task, progress=False)
        return {"episodes": episodes, "tried": len(m["tried"]), "wall_s": time.perf_counter() - t}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    res = {
        "render_ms_120x160_fast": render_ms(True),
        "render_ms_120x160_default": render_ms(False),
        "steps_per_s_one_env": steps_per_s_single(),
        "steps_per_s_16_lockstep_2_workers": steps_per_s_lockstep(),
    }
    print(json.dumps(res), flush=True)
    for task in ("transfer_cube", "insertion"):
        res[task] = {**scripted_success(task, args.seeds), "generate_50": generate_time(task)}
        print(task, json.dumps(res[task]), flush=True)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    sys.exit(main())
