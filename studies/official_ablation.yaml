# Issue 26's ablation: the authors' REMAC (remac.preset=official) with one of its differences from
# the paper's reading undone at a time, on mjc_swimmer, the level where the two readings disagree
# most (paper REMAC 0.98/0.65/0.08 at d = 0/2/4, official 0.30/0.05/0.01, naive 0.39/0.08/0.02;
# docs/results/official_remac.md). benchmarks/results/official_ablation.json.
#
#   remac-ft study status official_ablation
#   remac-ft study run official_ablation stage=swimmer jobs=2     # finetune + evaluate each variant
#   remac-ft study report official_ablation
#
# Every variant is a finetune of the same base (runs/flow_kinetix_mjc_swimmer/base: one PPO
# expert, 300 demonstrations, 10 k steps; pretrained from the recipe and the overrides below
# if missing) with the official preset and the swimmer's released settings (sigma = 1 throughout,
# lr 3e-4 constant), and one group of keys put back to the paper's reading. Evaluated with the
# `remac` method at h = 4, d = 0, 2, 4, 256 rollouts, the test seeds (a diagnosis of which
# difference costs what, not a choice: nothing is selected on these figures).
note: "issue 26: the official preset with one difference from the paper's reading undone at a time (mjc_swimmer)"
runs: runs/abl
episodes: 256
num_envs: 64
bases:
  swimmer: {recipe: flow_kinetix_mjc_swimmer, seed: 0, run_dir: runs/flow_kinetix_mjc_swimmer,
            overrides: [kinetix.expert_seeds=0, kinetix.expert_steps=503808, data.episodes=300]}
  official: {recipe: flow_kinetix_mjc_swimmer, seed: 0, run_dir: runs/abl/swimmer_official, base_from: swimmer,
             overrides: [kinetix.expert_seeds=0, kinetix.expert_steps=503808, data.episodes=300],
             finetune: [remac.preset=official, remac.sigma_schedule=constant, remac.sigma_value=1, remac.train.optim.lr=3e-4, remac.train.optim.warmup_steps=0]}
  # (1) the adapter: B initialised to zero (peft's default) instead of randomly
  b_zero: {recipe: flow_kinetix_mjc_swimmer, seed: 0, run_dir: runs/abl/swimmer_b_zero, base_from: swimmer,
           overrides: [kinetix.expert_seeds=0, kinetix.expert_steps=503808, data.episodes=300],
           finetune: [remac.preset=official, remac.sigma_schedule=constant, remac.sigma_value=1, remac.train.optim.lr=3e-4, remac.train.optim.warmup_steps=0,
                      remac.lora_init_b=zero]}
  # (1) the adapter: no delay gate, no mask input, no dropout (B still random)
  no_gate: {recipe: flow_kinetix_mjc_swimmer, seed: 0, run_dir: runs/abl/swimmer_no_gate, base_from: swimmer,
            overrides: [kinetix.expert_seeds=0, kinetix.expert_steps=503808, data.episodes=300],
            finetune: [remac.preset=official, remac.sigma_schedule=constant, remac.sigma_value=1, remac.train.optim.lr=3e-4, remac.train.optim.warmup_steps=0,
                       remac.adapter_gate=none, remac.mask_proj=false, remac.lora_dropout=0.0]}
  # (2) the clean prefix in rows < d of the training input
  clean_prefix: {recipe: flow_kinetix_mjc_swimmer, seed: 0, run_dir: runs/abl/swimmer_clean_prefix, base_from: swimmer,
                 overrides: [kinetix.expert_seeds=0, kinetix.expert_steps=503808, data.episodes=300],
                 finetune: [remac.preset=official, remac.sigma_schedule=constant, remac.sigma_value=1, remac.train.optim.lr=3e-4, remac.train.optim.warmup_steps=0,
                            remac.prefix_input=clean]}
  # (3) no keep term
  no_keep: {recipe: flow_kinetix_mjc_swimmer, seed: 0, run_dir: runs/abl/swimmer_no_keep, base_from: swimmer,
            overrides: [kinetix.expert_seeds=0, kinetix.expert_steps=503808, data.episodes=300],
            finetune: [remac.preset=official, remac.sigma_schedule=constant, remac.sigma_value=1, remac.train.optim.lr=3e-4, remac.train.optim.warmup_steps=0,
                       remac.keep_loss=0]}
  # (3) squared error instead of Charbonnier
  mse: {recipe: flow_kinetix_mjc_swimmer, seed: 0, run_dir: runs/abl/swimmer_mse, base_from: swimmer,
        overrides: [kinetix.expert_seeds=0, kinetix.expert_steps=503808, data.episodes=300],
        finetune: [remac.preset=official, remac.sigma_schedule=constant, remac.sigma_value=1, remac.train.optim.lr=3e-4, remac.train.optim.warmup_steps=0,
                   remac.charbonnier=false]}
  # (4) the paper's schedules: d annealed per step, sigma 1 -> 0 (piecewise linear, 0.2 .. 0.8)
  paper_schedules: {recipe: flow_kinetix_mjc_swimmer, seed: 0, run_dir: runs/abl/swimmer_paper_schedules, base_from: swimmer,
                    overrides: [kinetix.expert_seeds=0, kinetix.expert_steps=503808, data.episodes=300],
                    finetune: [remac.preset=official, remac.train.optim.lr=3e-4, remac.train.optim.warmup_steps=0,
                               remac.schedule_epochs=0, remac.sigma_schedule=piecewise_linear, remac.sigma_warmup=0.2, remac.sigma_end=0.8]}
  # (5) the recipe's optimisation: lr 5e-4 cosine, warm-up 100, weight decay 1e-4, clip 1
  paper_optim: {recipe: flow_kinetix_mjc_swimmer, seed: 0, run_dir: runs/abl/swimmer_paper_optim, base_from: swimmer,
                overrides: [kinetix.expert_seeds=0, kinetix.expert_steps=503808, data.episodes=300],
                finetune: [remac.preset=official, remac.sigma_schedule=constant, remac.sigma_value=1,
                           remac.train.optim.lr=5e-4, remac.train.optim.schedule=cosine, remac.train.optim.warmup_steps=100,
                           remac.train.optim.weight_decay=1e-4, remac.train.optim.grad_clip=1.0]}
  # (5) no EMA: the last weights evaluated
  no_ema: {recipe: flow_kinetix_mjc_swimmer, seed: 0, run_dir: runs/abl/swimmer_no_ema, base_from: swimmer,
           overrides: [kinetix.expert_seeds=0, kinetix.expert_steps=503808, data.episodes=300],
           finetune: [remac.preset=official, remac.sigma_schedule=constant, remac.sigma_value=1, remac.train.optim.lr=3e-4, remac.train.optim.warmup_steps=0,
                      remac.ema=0]}
  # the two largest single effects together (zero B + the paper's schedules), after the above
  b_zero_paper_schedules: {recipe: flow_kinetix_mjc_swimmer, seed: 0, run_dir: runs/abl/swimmer_b_zero_paper_schedules, base_from: swimmer,
                           overrides: [kinetix.expert_seeds=0, kinetix.expert_steps=503808, data.episodes=300],
                           finetune: [remac.preset=official, remac.train.optim.lr=3e-4, remac.train.optim.warmup_steps=0,
                                      remac.schedule_epochs=0, remac.sigma_schedule=piecewise_linear, remac.sigma_warmup=0.2, remac.sigma_end=0.8,
                                      remac.lora_init_b=zero]}
stages:
  swimmer:
    note: "mjc_swimmer, h = 4, d = 0/2/4, 256 rollouts, test seeds: official, and official with one difference undone"
    eval_seed: test
    evals:
      - {run: official, method: remac, delay: 0, horizons: [4]}
      - {run: official, method: remac, delay: 2, horizons: [4]}
      - {run: official, method: remac, delay: 4, horizons: [4]}
      - {run: b_zero, method: remac, delay: 0, horizons: [4]}
      - {run: b_zero, method: remac, delay: 2, horizons: [4]}
      - {run: b_zero, method: remac, delay: 4, horizons: [4]}
      - {run: no_gate, method: remac, delay: 0, horizons: [4]}
      - {run: no_gate, method: remac, delay: 2, horizons: [4]}
      - {run: no_gate, method: remac, delay: 4, horizons: [4]}
      - {run: clean_prefix, method: remac, delay: 0, horizons: [4]}
      - {run: clean_prefix, method: remac, delay: 2, horizons: [4]}
      - {run: clean_prefix, method: remac, delay: 4, horizons: [4]}
      - {run: no_keep, method: remac, delay: 0, horizons: [4]}
      - {run: no_keep, method: remac, delay: 2, horizons: [4]}
      - {run: no_keep, method: remac, delay: 4, horizons: [4]}
      - {run: mse, method: remac, delay: 0, horizons: [4]}
      - {run: mse, method: remac, delay: 2, horizons: [4]}
      - {run: mse, method: remac, delay: 4, horizons: [4]}
      - {run: paper_schedules, method: remac, delay: 0, horizons: [4]}
      - {run: paper_schedules, method: remac, delay: 2, horizons: [4]}
      - {run: paper_schedules, method: remac, delay: 4, horizons: [4]}
      - {run: paper_optim, method: remac, delay: 0, horizons: [4]}
      - {run: paper_optim, method: remac, delay: 2, horizons: [4]}
      - {run: paper_optim, method: remac, delay: 4, horizons: [4]}
      - {run: no_ema, method: remac, delay: 0, horizons: [4]}
      - {run: no_ema, method: remac, delay: 2, horizons: [4]}
      - {run: no_ema, method: remac, delay: 4, horizons: [4]}
      # (6) sampling: the official finetune sampled from noise (rows >= d) instead of A^0 = A_p
      - {run: official, method: remac, delay: 0, horizons: [4], overrides: [sampling.init=noise], tag: noise_init}
      - {run: official, method: remac, delay: 2, horizons: [4], overrides: [sampling.init=noise], tag: noise_init}
      - {run: official, method: remac, delay: 4, horizons: [4], overrides: [sampling.init=noise], tag: noise_init}
      # the two largest single effects together
      - {run: b_zero_paper_schedules, method: remac, delay: 0, horizons: [4]}
      - {run: b_zero_paper_schedules, method: remac, delay: 2, horizons: [4]}
      - {run: b_zero_paper_schedules, method: remac, delay: 4, horizons: [4]}
