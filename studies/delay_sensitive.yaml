# Calibration and tables of the delay-sensitive variants (SPEC section 8; remac_ft.variants):
# benchmarks/results/delay_sensitive.json.
#
#   remac-ft study status delay_sensitive                       # the stages and what is done
#   remac-ft study run delay_sensitive stage=pilot              # run (or resume) a stage
#   remac-ft study run delay_sensitive stage=full_flow_test jobs=2   # two processes share it
#   remac-ft study report delay_sensitive                       # only rebuild the results file
#
# A stage is a list of evaluations: (base run, method, d, the h list, eval overrides). Each is a
# `remac-ft eval` into RUN/eval_ds/<stage>_<method>_d<d>_h<hs>[_<tag>]/results.json; a finished
# one (on disk, or recorded in the committed file) is skipped. A missing base is pretrained
# first (resume=true picks up an interrupted one). Seeds: calibration (every choice of noise,
# mixture, motion) uses the validation evaluation seeds; the final tables the test seeds,
# which nothing was tuned on. Rows: one per (run, method, d, h) and one per (stage, run, tag,
# method, d) with h = "mean" (successes pooled over the evaluated h, one Wilson interval:
# remac_ft.execution.metrics.mean_over_horizons). `command:` is what measured the committed
# rows (the runner this spec replaced).
note: calibration and tables of the delay-sensitive variants
runs: runs/ds
episodes: 30
num_envs: 15
# the runs: reduced pilot bases (3000 steps), mechanism bases (one property removed at a time),
# and the calibrated candidate (moving cube, ref only, noise 0.02) at the recipe's full length;
# flow_moving_ref_full_remac: the recipe's REMAC (3000 steps) on the seed-0 full base
bases:
  flow_pilot: {recipe: flow_transfer_cube_dyn, seed: 0, run_dir: runs/pilot_flow_dyn, overrides: [pretrain.max_steps=3000, pretrain.val_every=500]}
  diffusion_pilot: {recipe: diffusion_transfer_cube_dyn, seed: 0, run_dir: runs/pilot_diffusion_dyn, overrides: [pretrain.max_steps=3000, pretrain.val_every=500]}
  flow_static_mm: {recipe: flow_transfer_cube_dyn, seed: 0, run_dir: runs/pilot_flow_static_mm, overrides: [task.name=transfer_cube, data.dir=data/ds_static_mm, pretrain.max_steps=3000, pretrain.val_every=500]}
  flow_moving_ref: {recipe: flow_transfer_cube_dyn, seed: 0, run_dir: runs/pilot_flow_moving_ref, overrides: [data.strategies=ref, data.dir=data/ds_moving_ref, pretrain.max_steps=3000, pretrain.val_every=500]}
  diffusion_moving_ref: {recipe: diffusion_transfer_cube_dyn, seed: 0, run_dir: runs/pilot_diffusion_moving_ref, overrides: [data.strategies=ref, data.dir=data/ds_moving_ref, pretrain.max_steps=3000, pretrain.val_every=500]}
  flow_moving_ref_full: {recipe: flow_transfer_cube_dyn, seed: 0, run_dir: runs/ds_flow_moving_ref_full, overrides: [data.strategies=ref, data.dir=data/ds_moving_ref]}
  diffusion_moving_ref_full: {recipe: diffusion_transfer_cube_dyn, seed: 0, run_dir: runs/ds_diffusion_moving_ref_full, overrides: [data.strategies=ref, data.dir=data/ds_moving_ref]}
  flow_moving_ref_full_s1: {recipe: flow_transfer_cube_dyn, seed: 1, run_dir: runs/ds_flow_moving_ref_full_s1, overrides: [data.strategies=ref, data.dir=data/ds_moving_ref]}
  flow_moving_ref_full_remac: {recipe: flow_transfer_cube_dyn, seed: 0, run_dir: runs/ds_flow_moving_ref_full_remac, base_from: flow_moving_ref_full,
    overrides: [data.strategies=ref, data.dir=data/ds_moving_ref], finetune: [remac.preset=paper]}
  flow_6k: {recipe: flow_transfer_cube_dyn, seed: 0, run_dir: runs/ds_flow_dyn_6k, overrides: [pretrain.max_steps=6000, pretrain.val_every=1000]}
stages:
  pilot:
    note: "reduced bases (3000 steps), a few cells, validation seeds"
    command: python benchmarks/delay_sensitive.py
    eval_seed: validation
    evals:
      - {run: flow_pilot, method: sync, delay: 0, horizons: [4, 8]}
      - {run: flow_pilot, method: naive, delay: 4, horizons: [4]}
      - {run: flow_pilot, method: sync, delay: 0, horizons: [4], overrides: [eval.action_noise_std=0], tag: no_noise}
      - {run: flow_pilot, method: naive, delay: 4, horizons: [4], overrides: [eval.action_noise_std=0], tag: no_noise}
      - {run: diffusion_pilot, method: sync, delay: 0, horizons: [4, 8]}
      - {run: diffusion_pilot, method: naive, delay: 4, horizons: [4]}
      - {run: diffusion_pilot, method: sync, delay: 0, horizons: [4], overrides: [eval.action_noise_std=0], tag: no_noise}
      - {run: diffusion_pilot, method: naive, delay: 4, horizons: [4], overrides: [eval.action_noise_std=0], tag: no_noise}
  mechanism:
    note: "flow pilot bases without the motion (resting cube) or without the mixture (ref only)"
    command: python benchmarks/delay_sensitive.py
    eval_seed: validation
    evals:
      - {run: flow_static_mm, method: sync, delay: 0, horizons: [4]}
      - {run: flow_static_mm, method: naive, delay: 4, horizons: [4]}
      - {run: flow_moving_ref, method: sync, delay: 0, horizons: [4]}
      - {run: flow_moving_ref, method: naive, delay: 4, horizons: [4]}
  candidate:
    note: "the best pilot base (moving cube, ref only): more cells"
    command: python benchmarks/delay_sensitive.py
    eval_seed: validation
    evals:
      - {run: flow_moving_ref, method: sync, delay: 0, horizons: [8]}
      - {run: flow_moving_ref, method: naive, delay: 2, horizons: [4]}
  candidate_diffusion:
    note: "the candidate variant (moving cube, ref only) with a diffusion pilot base"
    command: python benchmarks/delay_sensitive.py
    eval_seed: validation
    evals:
      - {run: diffusion_moving_ref, method: sync, delay: 0, horizons: [4, 8]}
      - {run: diffusion_moving_ref, method: naive, delay: 2, horizons: [4]}
      - {run: diffusion_moving_ref, method: naive, delay: 4, horizons: [4]}
  candidate_test:
    note: "the candidate's flow pilot base on the test seeds, 100 episodes a cell"
    command: python benchmarks/delay_sensitive.py
    eval_seed: test
    episodes: 100
    evals:
      - {run: flow_moving_ref, method: sync, delay: 0, horizons: [4, 8]}
      - {run: flow_moving_ref, method: naive, delay: 2, horizons: [4]}
      - {run: flow_moving_ref, method: naive, delay: 4, horizons: [4]}
  full_flow_test:
    note: "the candidate's full-length flow base (8000 steps) on the test seeds, every valid h"
    command: python benchmarks/delay_sensitive.py
    eval_seed: test
    episodes: 100
    evals:
      - {run: flow_moving_ref_full, method: sync, delay: 0, horizons: [4]}
      - {run: flow_moving_ref_full, method: sync, delay: 0, horizons: [8]}
      - {run: flow_moving_ref_full, method: naive, delay: 4, horizons: [4]}
      - {run: flow_moving_ref_full, method: naive, delay: 2, horizons: [2]}
      - {run: flow_moving_ref_full, method: naive, delay: 2, horizons: [3]}
      - {run: flow_moving_ref_full, method: naive, delay: 2, horizons: [4]}
      - {run: flow_moving_ref_full, method: naive, delay: 2, horizons: [5]}
      - {run: flow_moving_ref_full, method: naive, delay: 2, horizons: [6]}
      - {run: flow_moving_ref_full, method: sync, delay: 0, horizons: [1]}
      - {run: flow_moving_ref_full, method: sync, delay: 0, horizons: [2]}
      - {run: flow_moving_ref_full, method: sync, delay: 0, horizons: [3]}
      - {run: flow_moving_ref_full, method: sync, delay: 0, horizons: [5]}
      - {run: flow_moving_ref_full, method: sync, delay: 0, horizons: [6]}
      - {run: flow_moving_ref_full, method: sync, delay: 0, horizons: [7]}
      - {run: flow_moving_ref_full, method: naive, delay: 1, horizons: [1]}
      - {run: flow_moving_ref_full, method: naive, delay: 1, horizons: [2]}
      - {run: flow_moving_ref_full, method: naive, delay: 1, horizons: [3]}
      - {run: flow_moving_ref_full, method: naive, delay: 1, horizons: [4]}
      - {run: flow_moving_ref_full, method: naive, delay: 1, horizons: [5]}
      - {run: flow_moving_ref_full, method: naive, delay: 1, horizons: [6]}
      - {run: flow_moving_ref_full, method: naive, delay: 1, horizons: [7]}
      - {run: flow_moving_ref_full, method: naive, delay: 3, horizons: [3]}
      - {run: flow_moving_ref_full, method: naive, delay: 3, horizons: [4]}
      - {run: flow_moving_ref_full, method: naive, delay: 3, horizons: [5]}
  full_diffusion_test:
    note: "the candidate's full-length diffusion base (8000 steps) on the test seeds, every valid h"
    command: python benchmarks/delay_sensitive.py
    eval_seed: test
    episodes: 100
    evals:
      - {run: diffusion_moving_ref_full, method: sync, delay: 0, horizons: [4]}
      - {run: diffusion_moving_ref_full, method: sync, delay: 0, horizons: [8]}
      - {run: diffusion_moving_ref_full, method: naive, delay: 4, horizons: [4]}
      - {run: diffusion_moving_ref_full, method: naive, delay: 2, horizons: [2]}
      - {run: diffusion_moving_ref_full, method: naive, delay: 2, horizons: [3]}
      - {run: diffusion_moving_ref_full, method: naive, delay: 2, horizons: [4]}
      - {run: diffusion_moving_ref_full, method: naive, delay: 2, horizons: [5]}
      - {run: diffusion_moving_ref_full, method: naive, delay: 2, horizons: [6]}
      - {run: diffusion_moving_ref_full, method: sync, delay: 0, horizons: [1]}
      - {run: diffusion_moving_ref_full, method: sync, delay: 0, horizons: [2]}
      - {run: diffusion_moving_ref_full, method: sync, delay: 0, horizons: [3]}
      - {run: diffusion_moving_ref_full, method: sync, delay: 0, horizons: [5]}
      - {run: diffusion_moving_ref_full, method: sync, delay: 0, horizons: [6]}
      - {run: diffusion_moving_ref_full, method: sync, delay: 0, horizons: [7]}
      - {run: diffusion_moving_ref_full, method: naive, delay: 1, horizons: [1]}
      - {run: diffusion_moving_ref_full, method: naive, delay: 1, horizons: [2]}
      - {run: diffusion_moving_ref_full, method: naive, delay: 1, horizons: [3]}
      - {run: diffusion_moving_ref_full, method: naive, delay: 1, horizons: [4]}
      - {run: diffusion_moving_ref_full, method: naive, delay: 1, horizons: [5]}
      - {run: diffusion_moving_ref_full, method: naive, delay: 1, horizons: [6]}
      - {run: diffusion_moving_ref_full, method: naive, delay: 1, horizons: [7]}
      - {run: diffusion_moving_ref_full, method: naive, delay: 3, horizons: [3]}
      - {run: diffusion_moving_ref_full, method: naive, delay: 3, horizons: [4]}
      - {run: diffusion_moving_ref_full, method: naive, delay: 3, horizons: [5]}
  full_flow_base_methods:
    note: "te, rtc, bid on the full-length flow base (seed 0), d = 1..4, every valid h (test seeds)"
    command: python benchmarks/delay_sensitive.py
    eval_seed: test
    episodes: 100
    evals:
      - {run: flow_moving_ref_full, method: te, delay: 4, horizons: [4]}
      - {run: flow_moving_ref_full, method: rtc, delay: 4, horizons: [4]}
      - {run: flow_moving_ref_full, method: bid, delay: 4, horizons: [4]}
      - {run: flow_moving_ref_full, method: te, delay: 2, horizons: [2]}
      - {run: flow_moving_ref_full, method: rtc, delay: 2, horizons: [2]}
      - {run: flow_moving_ref_full, method: bid, delay: 2, horizons: [2]}
      - {run: flow_moving_ref_full, method: te, delay: 2, horizons: [3]}
      - {run: flow_moving_ref_full, method: rtc, delay: 2, horizons: [3]}
      - {run: flow_moving_ref_full, method: bid, delay: 2, horizons: [3]}
      - {run: flow_moving_ref_full, method: te, delay: 3, horizons: [3]}
      - {run: flow_moving_ref_full, method: rtc, delay: 3, horizons: [3]}
      - {run: flow_moving_ref_full, method: bid, delay: 3, horizons: [3]}
      - {run: flow_moving_ref_full, method: te, delay: 3, horizons: [4]}
      - {run: flow_moving_ref_full, method: rtc, delay: 3, horizons: [4]}
      - {run: flow_moving_ref_full, method: bid, delay: 3, horizons: [4]}
      - {run: flow_moving_ref_full, method: te, delay: 1, horizons: [1]}
      - {run: flow_moving_ref_full, method: rtc, delay: 1, horizons: [1]}
      - {run: flow_moving_ref_full, method: bid, delay: 1, horizons: [1]}
      - {run: flow_moving_ref_full, method: te, delay: 1, horizons: [2]}
      - {run: flow_moving_ref_full, method: rtc, delay: 1, horizons: [2]}
      - {run: flow_moving_ref_full, method: bid, delay: 1, horizons: [2]}
      - {run: flow_moving_ref_full, method: te, delay: 1, horizons: [3]}
      - {run: flow_moving_ref_full, method: rtc, delay: 1, horizons: [3]}
      - {run: flow_moving_ref_full, method: bid, delay: 1, horizons: [3]}
      - {run: flow_moving_ref_full, method: te, delay: 1, horizons: [4]}
      - {run: flow_moving_ref_full, method: rtc, delay: 1, horizons: [4]}
      - {run: flow_moving_ref_full, method: bid, delay: 1, horizons: [4]}
      - {run: flow_moving_ref_full, method: te, delay: 1, horizons: [5]}
      - {run: flow_moving_ref_full, method: rtc, delay: 1, horizons: [5]}
      - {run: flow_moving_ref_full, method: bid, delay: 1, horizons: [5]}
      - {run: flow_moving_ref_full, method: te, delay: 1, horizons: [6]}
      - {run: flow_moving_ref_full, method: rtc, delay: 1, horizons: [6]}
      - {run: flow_moving_ref_full, method: bid, delay: 1, horizons: [6]}
      - {run: flow_moving_ref_full, method: te, delay: 1, horizons: [7]}
      - {run: flow_moving_ref_full, method: rtc, delay: 1, horizons: [7]}
      - {run: flow_moving_ref_full, method: bid, delay: 1, horizons: [7]}
      - {run: flow_moving_ref_full, method: te, delay: 2, horizons: [4]}
      - {run: flow_moving_ref_full, method: rtc, delay: 2, horizons: [4]}
      - {run: flow_moving_ref_full, method: bid, delay: 2, horizons: [4]}
      - {run: flow_moving_ref_full, method: te, delay: 2, horizons: [5]}
      - {run: flow_moving_ref_full, method: rtc, delay: 2, horizons: [5]}
      - {run: flow_moving_ref_full, method: bid, delay: 2, horizons: [5]}
      - {run: flow_moving_ref_full, method: te, delay: 2, horizons: [6]}
      - {run: flow_moving_ref_full, method: rtc, delay: 2, horizons: [6]}
      - {run: flow_moving_ref_full, method: bid, delay: 2, horizons: [6]}
      - {run: flow_moving_ref_full, method: te, delay: 3, horizons: [5]}
      - {run: flow_moving_ref_full, method: rtc, delay: 3, horizons: [5]}
      - {run: flow_moving_ref_full, method: bid, delay: 3, horizons: [5]}
  full_flow_test_s1:
    note: "full_flow_test's cells on the second training seed (1) of the full-length flow base"
    command: python benchmarks/delay_sensitive.py
    eval_seed: test
    episodes: 100
    evals:
      - {run: flow_moving_ref_full_s1, method: sync, delay: 0, horizons: [4]}
      - {run: flow_moving_ref_full_s1, method: sync, delay: 0, horizons: [8]}
      - {run: flow_moving_ref_full_s1, method: naive, delay: 4, horizons: [4]}
      - {run: flow_moving_ref_full_s1, method: naive, delay: 2, horizons: [2]}
      - {run: flow_moving_ref_full_s1, method: naive, delay: 2, horizons: [3]}
      - {run: flow_moving_ref_full_s1, method: naive, delay: 2, horizons: [4]}
      - {run: flow_moving_ref_full_s1, method: naive, delay: 2, horizons: [5]}
      - {run: flow_moving_ref_full_s1, method: naive, delay: 2, horizons: [6]}
      - {run: flow_moving_ref_full_s1, method: sync, delay: 0, horizons: [1]}
      - {run: flow_moving_ref_full_s1, method: sync, delay: 0, horizons: [2]}
      - {run: flow_moving_ref_full_s1, method: sync, delay: 0, horizons: [3]}
      - {run: flow_moving_ref_full_s1, method: sync, delay: 0, horizons: [5]}
      - {run: flow_moving_ref_full_s1, method: sync, delay: 0, horizons: [6]}
      - {run: flow_moving_ref_full_s1, method: sync, delay: 0, horizons: [7]}
      - {run: flow_moving_ref_full_s1, method: naive, delay: 1, horizons: [1]}
      - {run: flow_moving_ref_full_s1, method: naive, delay: 1, horizons: [2]}
      - {run: flow_moving_ref_full_s1, method: naive, delay: 1, horizons: [3]}
      - {run: flow_moving_ref_full_s1, method: naive, delay: 1, horizons: [4]}
      - {run: flow_moving_ref_full_s1, method: naive, delay: 1, horizons: [5]}
      - {run: flow_moving_ref_full_s1, method: naive, delay: 1, horizons: [6]}
      - {run: flow_moving_ref_full_s1, method: naive, delay: 1, horizons: [7]}
      - {run: flow_moving_ref_full_s1, method: naive, delay: 3, horizons: [3]}
      - {run: flow_moving_ref_full_s1, method: naive, delay: 3, horizons: [4]}
      - {run: flow_moving_ref_full_s1, method: naive, delay: 3, horizons: [5]}
  full_flow_remac:
    note: "the recipe's REMAC on the full-length flow base (seed 0), d = 1..4 at h = d and d + 1"
    command: python benchmarks/delay_sensitive.py
    eval_seed: test
    episodes: 100
    evals:
      - {run: flow_moving_ref_full_remac, method: remac, delay: 4, horizons: [4]}
      - {run: flow_moving_ref_full_remac, method: remac, delay: 2, horizons: [2]}
      - {run: flow_moving_ref_full_remac, method: remac, delay: 2, horizons: [3]}
      - {run: flow_moving_ref_full_remac, method: remac, delay: 3, horizons: [3]}
      - {run: flow_moving_ref_full_remac, method: remac, delay: 3, horizons: [4]}
      - {run: flow_moving_ref_full_remac, method: remac, delay: 1, horizons: [1]}
      - {run: flow_moving_ref_full_remac, method: remac, delay: 1, horizons: [2]}
  full_flow_hd:
    note: "the full-length flow base without the execution noise at h = d and a neighbour (test seeds)"
    command: python benchmarks/delay_sensitive.py
    eval_seed: test
    episodes: 100
    evals:
      - {run: flow_moving_ref_full, method: naive, delay: 2, horizons: [2], overrides: [eval.action_noise_std=0], tag: no_noise}
      - {run: flow_moving_ref_full, method: naive, delay: 4, horizons: [4], overrides: [eval.action_noise_std=0], tag: no_noise}
      - {run: flow_moving_ref_full, method: naive, delay: 2, horizons: [3], overrides: [eval.action_noise_std=0], tag: no_noise}
      - {run: flow_moving_ref_full, method: sync, delay: 0, horizons: [2], overrides: [eval.action_noise_std=0], tag: no_noise}
      - {run: flow_moving_ref_full, method: naive, delay: 3, horizons: [3], overrides: [eval.action_noise_std=0], tag: no_noise}
  hd_pilot_bases:
    note: "the pilot bases (resting cube with the mixture; moving cube, ref only) at h = d and h = d + 1"
    command: python benchmarks/delay_sensitive.py
    eval_seed: test
    episodes: 100
    evals:
      - {run: flow_static_mm, method: naive, delay: 2, horizons: [2]}
      - {run: flow_static_mm, method: naive, delay: 2, horizons: [3]}
      - {run: flow_static_mm, method: sync, delay: 0, horizons: [2]}
      - {run: flow_static_mm, method: sync, delay: 0, horizons: [3]}
      - {run: flow_moving_ref, method: naive, delay: 2, horizons: [2]}
      - {run: flow_moving_ref, method: naive, delay: 2, horizons: [3]}
      - {run: flow_moving_ref, method: sync, delay: 0, horizons: [2]}
      - {run: flow_moving_ref, method: sync, delay: 0, horizons: [3]}
  pilot6k:
    note: "a longer flow base (6000 of the recipe's 8000 steps), the pilot cells + naive d = 2"
    command: python benchmarks/delay_sensitive.py
    eval_seed: validation
    evals:
      - {run: flow_6k, method: sync, delay: 0, horizons: [4, 8]}
      - {run: flow_6k, method: naive, delay: 4, horizons: [4]}
      - {run: flow_6k, method: sync, delay: 0, horizons: [4], overrides: [eval.action_noise_std=0], tag: no_noise}
      - {run: flow_6k, method: naive, delay: 4, horizons: [4], overrides: [eval.action_noise_std=0], tag: no_noise}
      - {run: flow_6k, method: naive, delay: 2, horizons: [4]}
