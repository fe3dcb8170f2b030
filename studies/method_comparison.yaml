# Every method on one harness, on the delay-sensitive variant (issue 13): method_comparison.json.
#
#   remac-ft study status method_comparison                  # jobs done / running / missing, CPU-hours left
#   remac-ft study run method_comparison stage=select        # validation seeds: which REMAC recipe is "best"
#   remac-ft study run method_comparison stage=flow_dyn      # test seeds: the table (resumes)
#   remac-ft study run method_comparison stage=flow_dyn jobs=2            # two processes share it
#   remac-ft study run method_comparison stage=flow_dyn executor=ray address=auto   # on a Ray cluster
#   remac-ft study report method_comparison                  # only rebuild the results files
#
# A stage is a list of rows (a method, the finetune it runs on, its sampling overrides) over
# training seeds and delays; every valid h of each d is evaluated (P = the setup's chunk: h
# from max(1, d) to P - d) unless the stage names its cells. Each (row, seed, d) is one job,
# after the finetune and the base it needs. Rows of benchmarks/results/method_comparison.json
# (merged by key with the rows other studies wrote, remac_ft/studies/rows.py): one per
# (method, d, h) and one per (method, d) with h = "mean", each pooling the training seeds
# (per_seed keeps the spread). `command:` is what measured a stage's committed rows (the
# runner this spec replaced); a stage without one records `remac-ft study run ...`.
note: every method on one harness, on the delay-sensitive variant (issue 13)
runs: runs/mc
episodes: 100
num_envs: 15
# the bases: the delay-sensitive study's full-length flow and diffusion bases (three training
# seeds each), and the shipped flow transfer cube's (the recipe as `remac-ft pretrain` runs it)
bases:
  diffusion_moving_ref_full: {recipe: diffusion_transfer_cube_dyn, seed: 0, run_dir: runs/ds_diffusion_moving_ref_full, overrides: [data.strategies=ref, data.dir=data/ds_moving_ref]}
  diffusion_moving_ref_full_s1: {recipe: diffusion_transfer_cube_dyn, seed: 1, run_dir: runs/ds_diffusion_moving_ref_full_s1, overrides: [data.strategies=ref, data.dir=data/ds_moving_ref]}
  diffusion_moving_ref_full_s2: {recipe: diffusion_transfer_cube_dyn, seed: 2, run_dir: runs/ds_diffusion_moving_ref_full_s2, overrides: [data.strategies=ref, data.dir=data/ds_moving_ref]}
  flow_moving_ref_full: {recipe: flow_transfer_cube_dyn, seed: 0, run_dir: runs/ds_flow_moving_ref_full, overrides: [data.strategies=ref, data.dir=data/ds_moving_ref]}
  flow_moving_ref_full_s1: {recipe: flow_transfer_cube_dyn, seed: 1, run_dir: runs/ds_flow_moving_ref_full_s1, overrides: [data.strategies=ref, data.dir=data/ds_moving_ref]}
  flow_moving_ref_full_s2: {recipe: flow_transfer_cube_dyn, seed: 2, run_dir: runs/ds_flow_moving_ref_full_s2, overrides: [data.strategies=ref, data.dir=data/ds_moving_ref]}
  flow_transfer_cube: {recipe: flow_transfer_cube, seed: 0, run_dir: runs/flow_transfer_cube, overrides: []}
setups:
  # the calibrated variant (issue 12): moving cube, the `ref` strategy only, execution noise 0.02
  flow:
    {policy: flow, recipe: flow_transfer_cube_dyn, overrides: [data.strategies=ref, data.dir=data/ds_moving_ref],
     bases: {0: flow_moving_ref_full, 1: flow_moving_ref_full_s1, 2: flow_moving_ref_full_s2}, runs: moving_ref,
     noise: 0.02, task: transfer_cube_moving, variant: moving_ref, chunk: 8}
  diffusion:
    {policy: diffusion, recipe: diffusion_transfer_cube_dyn, overrides: [data.strategies=ref, data.dir=data/ds_moving_ref],
     bases: {0: diffusion_moving_ref_full, 1: diffusion_moving_ref_full_s1, 2: diffusion_moving_ref_full_s2},
     runs: moving_ref_diffusion, noise: 0.02, task: transfer_cube_moving, variant: moving_ref, chunk: 8}
  # the shipped task (static cube, joint velocities observed, no execution noise, P = 16)
  flow_tc:
    {policy: flow, recipe: flow_transfer_cube, bases: {0: flow_transfer_cube}, runs: flow_transfer_cube,
     noise: 0.0, task: transfer_cube, variant: standard, chunk: 16}
# finetunes: remac.* overrides on the setup's recipe (same data and seed as its base).
# lora: the paper's "+LoRA" (every REMAC component off); ttrtc: training-time RTC (SPEC section 9);
# paper: the paper's REMAC; best: the provisional preset (before `select`); best_chunk_time: a
# candidate of `select`; best_anneal: the chosen one, today's remac.preset=best; best_anneal_nocurr:
# diffusion's candidate (today's preset, curriculum off). remac.preset is pinned everywhere: the
# _dyn recipes default to best, chosen by this comparison.
finetunes:
  lora: [remac.prefix_mask=false, remac.curriculum=false, remac.delta_loss=false, remac.preset=paper]
  ttrtc: [remac.method=ttrtc, remac.preset=paper]
  paper: [remac.preset=paper]
  best: [remac.preset=best, remac.anneal_delays=false]
  best_chunk_time: [remac.preset=best, remac.anneal_delays=false, remac.prefix_time=chunk]
  best_anneal: [remac.preset=best, remac.anneal_delays=true]
  best_anneal_nocurr: [remac.preset=best, remac.anneal_delays=true, remac.curriculum=false]
  official: [remac.preset=official]  # the authors' released REMAC (issue 26; remac_ft/config/presets.py)
  # issue 26's ALOHA ablation: the official preset with one difference from the paper's reading undone
  official_b_zero: [remac.preset=official, remac.lora_init_b=zero]
  official_no_gate: [remac.preset=official, remac.adapter_gate=none, remac.mask_proj=false, remac.lora_dropout=0.0]
  official_clean_prefix: [remac.preset=official, remac.prefix_input=clean]
row_sets:
  # the peers of flow_dyn; te, rtc, bid, lora and remac are cut to h = d on the seeds 1-2 (the CPU budget)
  peers:
    - {method: sync, harness: sync, delays: [0]}
    - {method: naive, harness: naive}
    - {method: te, harness: te, hd_seeds: [1, 2]}
    - {method: rtc, harness: rtc, hd_seeds: [1, 2]}
    - {method: bid, harness: bid, hd_seeds: [1, 2]}
    - {method: lora, harness: remac, finetune: lora, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4], hd_seeds: [1, 2], hd_delays: [1]}
    - {method: ttrtc, harness: ttrtc, finetune: ttrtc, delays: [0, 1, 2, 3, 4]}
    - {method: remac, harness: remac, finetune: paper, sampling: [sampling.init=prefix], delays: [0, 1, 2, 3, 4], hd_seeds: [1, 2], hd_delays: [1]}
  # remac_best: today's preset (`select`'s choice); the provisional preset's rows were measured
  # before the choice and stay as their own rows
  best:
    - {method: remac_best, harness: remac, finetune: best_anneal, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4]}
    - {method: "remac_best+rtc", harness: "remac+rtc", finetune: best_anneal, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4], hd_seeds: [0, 1, 2]}
    - {method: remac_provisional, harness: remac, finetune: best, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4], hd_seeds: [1, 2], hd_delays: [1]}
    - {method: "remac_provisional+rtc", harness: "remac+rtc", finetune: best, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4], hd_seeds: [0, 1, 2]}
stages:
  select:
    note: "which REMAC recipe is `best`: candidates on the seed-0 base, validation seeds"
    setup: flow
    seeds: [0]
    eval_seed: validation
    cells: [[0, 2], [0, 4], [0, 8], [1, 1], [2, 2], [2, 4], [3, 3], [4, 4]]
    results: own
    command: python benchmarks/method_comparison.py select
    rows:
      - {method: remac, harness: remac, finetune: paper, sampling: [sampling.init=prefix], delays: [0, 1, 2, 3, 4]}
      - {method: provisional, harness: remac, finetune: best, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4]}
      - {method: "provisional+init_prefix", harness: remac, finetune: best, sampling: [sampling.init=prefix], delays: [0, 1, 2, 3, 4]}
      - {method: "provisional+chunk_time", harness: remac, finetune: best_chunk_time, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4]}
      - {method: "provisional+anneal", harness: remac, finetune: best_anneal, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4]}
      - {method: lora, harness: remac, finetune: lora, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4]}
      - {method: ttrtc, harness: ttrtc, finetune: ttrtc, delays: [0, 1, 2, 3, 4]}
      - {method: naive, harness: naive}
      - {method: sync, harness: sync, delays: [0]}
  diffusion_select:
    note: "which REMAC recipe is `best` on diffusion: candidates on the seed-0 diffusion base, validation seeds"
    setup: diffusion
    seeds: [0]
    eval_seed: validation
    cells: [[0, 1], [0, 2], [0, 4], [0, 8], [2, 2], [4, 4]]
    results: own
    command: python benchmarks/method_comparison.py diffusion_select
    rows:
      - {method: flow_best, harness: remac, finetune: best_anneal, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4]}
      - {method: provisional, harness: remac, finetune: best, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4]}
      - {method: flow_best-curriculum, harness: remac, finetune: best_anneal_nocurr, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4]}
      - {method: lora, harness: remac, finetune: lora, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4]}
      - {method: naive, harness: naive, delays: [2, 4]}
      - {method: sync, harness: sync, delays: [0]}
  flow_dyn:
    note: "every method on the calibrated flow variant, training seeds 0-2, test seeds"
    setup: flow
    seeds: [0, 1, 2]
    eval_seed: test
    command: python benchmarks/method_comparison.py flow_dyn
    rows: [best, peers]
  # the same methods on the diffusion base, cut harder to fit the CPU (a diffusion BID cell costs
  # ~8 min here, a finetune ~8 min); remac_best is diffusion's own preset (`diffusion_select`:
  # every REMAC training term off, so its finetune is lora's); remac_flow_best is flow's preset
  diffusion_dyn:
    note: "every method on the calibrated variant with the diffusion base, training seeds 0-2, test seeds"
    setup: diffusion
    seeds: [0, 1, 2]
    eval_seed: test
    command: python benchmarks/method_comparison.py diffusion_dyn
    rows:
      - {method: remac_best, harness: remac, finetune: lora, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4], hd_seeds: [1, 2], d0_seeds: [1, 2]}
      - {method: remac_flow_best, harness: remac, finetune: best_anneal, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4], seeds: [0, 1]}
      - {method: "remac_flow_best+rtc", harness: "remac+rtc", finetune: best_anneal, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4], hd_seeds: [0, 1], seeds: [0, 1]}
      - {method: sync, harness: sync, delays: [0]}
      - {method: naive, harness: naive, hd_seeds: [2]}
      - {method: te, harness: te, hd_seeds: [0, 1, 2]}
      - {method: rtc, harness: rtc, hd_seeds: [0, 1, 2]}
      - {method: bid, harness: bid, hd_seeds: [0], seeds: [0]}
      - {method: lora, harness: remac, finetune: lora, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4], seeds: [0]}
      - {method: ttrtc, harness: ttrtc, finetune: ttrtc, delays: [0, 1, 2, 3, 4], hd_seeds: [1], seeds: [0, 1]}
      - {method: remac, harness: remac, finetune: paper, sampling: [sampling.init=prefix], delays: [0, 1, 2, 3, 4], seeds: [0]}
  # issue 26: the authors' REMAC beside the comparison's rows (best, ttrtc, rtc: flow_dyn and
  # diffusion_dyn); the same finetune length (3000 steps) and data as every other finetune here
  flow_official:
    note: "the authors' REMAC (remac.preset=official) on the calibrated flow variant, training seeds 0-2, test seeds"
    setup: flow
    seeds: [0, 1, 2]
    eval_seed: test
    rows:
      # every valid h on seed 0; seeds 1-2 every h at d = 0 and h = d at d = 1-4 (the CPU budget;
      # the comparison's remac rows are cut the same way)
      - {method: remac_official, harness: remac, finetune: official, sampling: [sampling.init=prefix], delays: [0, 1, 2, 3, 4], hd_seeds: [1, 2], d0_seeds: [1, 2]}
  diffusion_official:
    note: "the authors' REMAC (remac.preset=official) on the calibrated variant with the diffusion base, training seeds 0-1, test seeds"
    setup: diffusion
    seeds: [0, 1]  # seed 2 cut to fit one session's CPU (the stage resumes: add it)
    eval_seed: test
    # four cells (a gated diffusion h = 1 cell costs ~15 min here): d = 0 at h = 4 and 8, h = d at 2 and 4
    cells: [[0, 4], [0, 8], [2, 2], [4, 4]]
    rows:
      - {method: remac_official, harness: remac, finetune: official, sampling: [sampling.init=prefix], delays: [0, 2, 4]}
  # which difference costs what on the flow variant (validation seeds, seed-0 base, the cells and
  # episodes of the peers spec's flow_select, where official / best / paper are measured)
  flow_official_ablation:
    note: "the official preset with one difference undone at a time, flow variant, seed-0 base, validation seeds"
    setup: flow
    seeds: [0]
    eval_seed: validation
    episodes: 50
    cells: [[0, 2], [0, 4], [1, 1], [2, 2], [2, 4], [3, 3], [4, 4]]
    results: own
    rows:
      - {method: official_b_zero, harness: remac, finetune: official_b_zero, sampling: [sampling.init=prefix], delays: [0, 1, 2, 3, 4]}
      - {method: official_no_gate, harness: remac, finetune: official_no_gate, sampling: [sampling.init=prefix], delays: [0, 1, 2, 3, 4]}
      - {method: official_clean_prefix, harness: remac, finetune: official_clean_prefix, sampling: [sampling.init=prefix], delays: [0, 1, 2, 3, 4]}
  # no regression on the shipped task: the preset against the base at h = 4, 8, 12
  flow_tc:
    note: "REMAC (best) on the shipped flow transfer cube (static cube, joint velocities, no noise), training seed 0, test seeds"
    setup: flow_tc
    seeds: [0]
    eval_seed: test
    cells: [[0, 4], [0, 8], [0, 12], [1, 4], [1, 8], [1, 12], [2, 4], [2, 8], [2, 12], [3, 4], [3, 8], [3, 12], [4, 4], [4, 8], [4, 12]]
    command: python benchmarks/method_comparison.py flow_tc
    rows:
      - {method: remac_best, harness: remac, finetune: best_anneal, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4]}
      - {method: sync, harness: sync, delays: [0]}
      - {method: naive, harness: naive}
reports:
  # issue 13's targets for remac_best (means over valid h; naive's d = 0 is sync's)
  targets: {method: remac_best, at_d: 4, sync_as: naive, peers: {naive: 0.20, rtc: 0.0, ttrtc: 0.0, te: 0.0},
            every_d: {peer: naive, slack: 0.02}, drop: {peer: naive, fraction: 0.5, moonshot: 0.05}}
