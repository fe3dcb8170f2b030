# Issue 26, ACT's part: ACT's own REMAC preset chosen on the validation seeds among the paper's,
# `remac.anneal_delays=false`, the official (gated adapter), and `remac.prefix_conditioning=true`
# with each, on the main job's base (runs/act_transfer_cube/base); the chosen one reported on the
# test seeds beside naive. benchmarks/results/act_preset.json.
#
#   remac-ft study run act_preset stage=select jobs=2     # the finetunes + validation cells
#   remac-ft study run act_preset stage=a2c2_test         # A2C2 on the same base (issue 28)
#   remac-ft study run act_preset stage=a2c2_select       # A2C2 with training noise on its state input
#   remac-ft study run act_preset stage=a2c2_noise_test   #   (validation), the chosen one on test seeds
#   remac-ft study run act_preset stage=test              # naive, paper and the chosen preset, test seeds
#   remac-ft study run act_preset stage=gated_test        # VLASH gated on the delay (issue 28)
#   remac-ft study report act_preset
#
# Cells: the recipe's (h = 12, d = 0, 2, 4, 6, 8) and h = 4 (d = 0, 2, 4), where naive breaks.
# Validation: the recipe's 50 episodes a cell; test: 100.
note: "issue 26: ACT's REMAC preset chosen on validation seeds (paper, no annealing, official; each with and without prefix conditioning)"
runs: runs/abl
episodes: 50
num_envs: 25
bases:
  act: {recipe: act_transfer_cube, seed: 0, run_dir: runs/act_transfer_cube}
  paper: {recipe: act_transfer_cube, seed: 0, run_dir: runs/act_transfer_cube, base_from: act}  # the main job's own finetune (the paper's preset)
  no_anneal: {recipe: act_transfer_cube, seed: 0, run_dir: runs/abl/act_no_anneal, base_from: act, finetune: [remac.preset=paper, remac.anneal_delays=false]}
  official: {recipe: act_transfer_cube, seed: 0, run_dir: runs/act_transfer_cube_official, base_from: act, finetune: [remac.preset=official]}
  paper_prefix: {recipe: act_transfer_cube, seed: 0, run_dir: runs/abl/act_paper_prefix, base_from: act, finetune: [remac.preset=paper, remac.prefix_conditioning=true]}
  no_anneal_prefix: {recipe: act_transfer_cube, seed: 0, run_dir: runs/abl/act_no_anneal_prefix, base_from: act, finetune: [remac.preset=paper, remac.anneal_delays=false, remac.prefix_conditioning=true]}
  official_prefix: {recipe: act_transfer_cube, seed: 0, run_dir: runs/abl/act_official_prefix, base_from: act, finetune: [remac.preset=official, remac.prefix_conditioning=true, remac.prefix_input=clean]}
  # issue 28: A2C2's head on the main job's ACT base (ALOHA's 50 episodes: 16 epochs are ~560 steps,
  # mostly warm-up, so 1500 steps, lr 3e-4, warm-up 100 as on the ALOHA variants; not chosen here)
  act_a2c2: {recipe: act_transfer_cube, seed: 0, run_dir: runs/act_transfer_cube,
             finetune: [remac.method=a2c2, a2c2.train.max_steps=1500, a2c2.train.optim.lr=3e-4, a2c2.train.optim.warmup_steps=100]}
  # the same head with Gaussian noise (std in normalized units) on its state input in training
  # (a2c2.state_noise): bounds the per-tick state feedback that breaks ACT (docs/results/peers_a2c2.md)
  act_a2c2_sn01: {recipe: act_transfer_cube, seed: 0, run_dir: runs/abl/act_a2c2_sn01, base_from: act,
                  finetune: [remac.method=a2c2, a2c2.train.max_steps=1500, a2c2.train.optim.lr=3e-4, a2c2.train.optim.warmup_steps=100, a2c2.state_noise=0.1]}
  act_a2c2_sn05: {recipe: act_transfer_cube, seed: 0, run_dir: runs/abl/act_a2c2_sn05, base_from: act,
                  finetune: [remac.method=a2c2, a2c2.train.max_steps=1500, a2c2.train.optim.lr=3e-4, a2c2.train.optim.warmup_steps=100, a2c2.state_noise=0.5]}
  act_a2c2_sn2: {recipe: act_transfer_cube, seed: 0, run_dir: runs/abl/act_a2c2_sn2, base_from: act,
                 finetune: [remac.method=a2c2, a2c2.train.max_steps=1500, a2c2.train.optim.lr=3e-4, a2c2.train.optim.warmup_steps=100, a2c2.state_noise=2.0]}
  # issue 28: VLASH's offset finetune on the same base (ALOHA: absolute joint targets)
  act_vlash: {recipe: act_transfer_cube, seed: 0, run_dir: runs/abl/act_vlash, base_from: act, finetune: [remac.method=vlash]}
stages:
  select:
    note: "every candidate and naive at the recipe's cells and at h = 4, validation seeds, 50 episodes"
    eval_seed: validation
    evals:
      - {run: act, method: naive, delay: 0, horizons: [12]}
      - {run: act, method: naive, delay: 2, horizons: [12]}
      - {run: act, method: naive, delay: 4, horizons: [12]}
      - {run: act, method: naive, delay: 6, horizons: [12]}
      - {run: act, method: naive, delay: 8, horizons: [12]}
      - {run: act, method: naive, delay: 0, horizons: [4]}
      - {run: act, method: naive, delay: 2, horizons: [4]}
      - {run: act, method: naive, delay: 4, horizons: [4]}
      - {run: paper, method: remac, delay: 0, horizons: [12]}
      - {run: paper, method: remac, delay: 2, horizons: [12]}
      - {run: paper, method: remac, delay: 4, horizons: [12]}
      - {run: paper, method: remac, delay: 6, horizons: [12]}
      - {run: paper, method: remac, delay: 8, horizons: [12]}
      - {run: paper, method: remac, delay: 0, horizons: [4]}
      - {run: paper, method: remac, delay: 2, horizons: [4]}
      - {run: paper, method: remac, delay: 4, horizons: [4]}
      - {run: no_anneal, method: remac, delay: 0, horizons: [12]}
      - {run: no_anneal, method: remac, delay: 2, horizons: [12]}
      - {run: no_anneal, method: remac, delay: 4, horizons: [12]}
      - {run: no_anneal, method: remac, delay: 6, horizons: [12]}
      - {run: no_anneal, method: remac, delay: 8, horizons: [12]}
      - {run: no_anneal, method: remac, delay: 0, horizons: [4]}
      - {run: no_anneal, method: remac, delay: 2, horizons: [4]}
      - {run: no_anneal, method: remac, delay: 4, horizons: [4]}
      - {run: official, method: remac, delay: 0, horizons: [12]}
      - {run: official, method: remac, delay: 2, horizons: [12]}
      - {run: official, method: remac, delay: 4, horizons: [12]}
      - {run: official, method: remac, delay: 6, horizons: [12]}
      - {run: official, method: remac, delay: 8, horizons: [12]}
      - {run: official, method: remac, delay: 0, horizons: [4]}
      - {run: official, method: remac, delay: 2, horizons: [4]}
      - {run: official, method: remac, delay: 4, horizons: [4]}
      - {run: paper_prefix, method: remac, delay: 0, horizons: [12]}
      - {run: paper_prefix, method: remac, delay: 2, horizons: [12]}
      - {run: paper_prefix, method: remac, delay: 4, horizons: [12]}
      - {run: paper_prefix, method: remac, delay: 6, horizons: [12]}
      - {run: paper_prefix, method: remac, delay: 8, horizons: [12]}
      - {run: paper_prefix, method: remac, delay: 0, horizons: [4]}
      - {run: paper_prefix, method: remac, delay: 2, horizons: [4]}
      - {run: paper_prefix, method: remac, delay: 4, horizons: [4]}
      - {run: no_anneal_prefix, method: remac, delay: 0, horizons: [12]}
      - {run: no_anneal_prefix, method: remac, delay: 2, horizons: [12]}
      - {run: no_anneal_prefix, method: remac, delay: 4, horizons: [12]}
      - {run: no_anneal_prefix, method: remac, delay: 6, horizons: [12]}
      - {run: no_anneal_prefix, method: remac, delay: 8, horizons: [12]}
      - {run: no_anneal_prefix, method: remac, delay: 0, horizons: [4]}
      - {run: no_anneal_prefix, method: remac, delay: 2, horizons: [4]}
      - {run: no_anneal_prefix, method: remac, delay: 4, horizons: [4]}
      - {run: official_prefix, method: remac, delay: 0, horizons: [12]}
      - {run: official_prefix, method: remac, delay: 2, horizons: [12]}
      - {run: official_prefix, method: remac, delay: 4, horizons: [12]}
      - {run: official_prefix, method: remac, delay: 6, horizons: [12]}
      - {run: official_prefix, method: remac, delay: 8, horizons: [12]}
      - {run: official_prefix, method: remac, delay: 0, horizons: [4]}
      - {run: official_prefix, method: remac, delay: 2, horizons: [4]}
      - {run: official_prefix, method: remac, delay: 4, horizons: [4]}
  a2c2_test:
    note: "issue 28: A2C2 on the ACT base at h = 4 (naive's collapse) and h = 12, test seeds, 50 episodes"
    eval_seed: test
    evals:
      - {run: act_a2c2, method: a2c2, delay: 0, horizons: [4]}
      - {run: act_a2c2, method: a2c2, delay: 2, horizons: [4]}
      - {run: act_a2c2, method: a2c2, delay: 4, horizons: [4]}
      - {run: act_a2c2, method: a2c2, delay: 0, horizons: [12]}
      - {run: act_a2c2, method: a2c2, delay: 4, horizons: [12]}
      - {run: act_a2c2, method: a2c2, delay: 8, horizons: [12]}
  a2c2_select:
    note: "A2C2 without and with training noise on the head's state input (0.1, 0.5, 2.0), validation seeds, 50 episodes (naive: stage select)"
    eval_seed: validation
    evals:
      - {run: act_a2c2, method: a2c2, delay: 0, horizons: [12]}
      - {run: act_a2c2, method: a2c2, delay: 4, horizons: [12]}
      - {run: act_a2c2, method: a2c2, delay: 8, horizons: [12]}
      - {run: act_a2c2, method: a2c2, delay: 0, horizons: [4]}
      - {run: act_a2c2, method: a2c2, delay: 2, horizons: [4]}
      - {run: act_a2c2, method: a2c2, delay: 4, horizons: [4]}
      - {run: act_a2c2_sn01, method: a2c2, delay: 0, horizons: [12]}
      - {run: act_a2c2_sn01, method: a2c2, delay: 4, horizons: [12]}
      - {run: act_a2c2_sn01, method: a2c2, delay: 8, horizons: [12]}
      - {run: act_a2c2_sn01, method: a2c2, delay: 0, horizons: [4]}
      - {run: act_a2c2_sn01, method: a2c2, delay: 2, horizons: [4]}
      - {run: act_a2c2_sn01, method: a2c2, delay: 4, horizons: [4]}
      - {run: act_a2c2_sn05, method: a2c2, delay: 0, horizons: [12]}
      - {run: act_a2c2_sn05, method: a2c2, delay: 4, horizons: [12]}
      - {run: act_a2c2_sn05, method: a2c2, delay: 8, horizons: [12]}
      - {run: act_a2c2_sn05, method: a2c2, delay: 0, horizons: [4]}
      - {run: act_a2c2_sn05, method: a2c2, delay: 2, horizons: [4]}
      - {run: act_a2c2_sn05, method: a2c2, delay: 4, horizons: [4]}
      - {run: act_a2c2_sn2, method: a2c2, delay: 0, horizons: [12]}
      - {run: act_a2c2_sn2, method: a2c2, delay: 4, horizons: [12]}
      - {run: act_a2c2_sn2, method: a2c2, delay: 8, horizons: [12]}
      - {run: act_a2c2_sn2, method: a2c2, delay: 0, horizons: [4]}
      - {run: act_a2c2_sn2, method: a2c2, delay: 2, horizons: [4]}
      - {run: act_a2c2_sn2, method: a2c2, delay: 4, horizons: [4]}
  a2c2_noise_test:
    note: "a2c2_select's best by the mean over its cells (state_noise 2.0; none within 0.02 of naive at h = 4, d = 0), test seeds, 100 episodes"
    eval_seed: test
    episodes: 100
    evals:
      - {run: act_a2c2_sn2, method: a2c2, delay: 0, horizons: [12]}
      - {run: act_a2c2_sn2, method: a2c2, delay: 2, horizons: [12]}
      - {run: act_a2c2_sn2, method: a2c2, delay: 4, horizons: [12]}
      - {run: act_a2c2_sn2, method: a2c2, delay: 6, horizons: [12]}
      - {run: act_a2c2_sn2, method: a2c2, delay: 8, horizons: [12]}
      - {run: act_a2c2_sn2, method: a2c2, delay: 0, horizons: [4]}
      - {run: act_a2c2_sn2, method: a2c2, delay: 2, horizons: [4]}
      - {run: act_a2c2_sn2, method: a2c2, delay: 4, horizons: [4]}
  test:
    note: "the validation stage's best candidate by the mean over its cells (no_anneal: 0.660 vs naive 0.667; no candidate within 0.02 of naive at every cell), the current default (paper) and naive, test seeds, 100 episodes"
    eval_seed: test
    episodes: 100
    evals:
      - {run: act, method: naive, delay: 0, horizons: [12]}
      - {run: act, method: naive, delay: 2, horizons: [12]}
      - {run: act, method: naive, delay: 4, horizons: [12]}
      - {run: act, method: naive, delay: 6, horizons: [12]}
      - {run: act, method: naive, delay: 8, horizons: [12]}
      - {run: act, method: naive, delay: 0, horizons: [4]}
      - {run: act, method: naive, delay: 2, horizons: [4]}
      - {run: act, method: naive, delay: 4, horizons: [4]}
      - {run: paper, method: remac, delay: 0, horizons: [12]}
      - {run: paper, method: remac, delay: 2, horizons: [12]}
      - {run: paper, method: remac, delay: 4, horizons: [12]}
      - {run: paper, method: remac, delay: 6, horizons: [12]}
      - {run: paper, method: remac, delay: 8, horizons: [12]}
      - {run: paper, method: remac, delay: 0, horizons: [4]}
      - {run: paper, method: remac, delay: 2, horizons: [4]}
      - {run: paper, method: remac, delay: 4, horizons: [4]}
      - {run: no_anneal, method: remac, delay: 0, horizons: [12]}
      - {run: no_anneal, method: remac, delay: 2, horizons: [12]}
      - {run: no_anneal, method: remac, delay: 4, horizons: [12]}
      - {run: no_anneal, method: remac, delay: 6, horizons: [12]}
      - {run: no_anneal, method: remac, delay: 8, horizons: [12]}
      - {run: no_anneal, method: remac, delay: 0, horizons: [4]}
      - {run: no_anneal, method: remac, delay: 2, horizons: [4]}
      - {run: no_anneal, method: remac, delay: 4, horizons: [4]}
  peers_test:
    note: "issue 28: temporal ensembling and VLASH on the same base and test cells (100 episodes)"
    eval_seed: test
    episodes: 100
    evals:
      - {run: act, method: te, delay: 0, horizons: [12]}
      - {run: act, method: te, delay: 2, horizons: [12]}
      - {run: act, method: te, delay: 4, horizons: [12]}
      - {run: act, method: te, delay: 6, horizons: [12]}
      - {run: act, method: te, delay: 8, horizons: [12]}
      - {run: act, method: te, delay: 0, horizons: [4]}
      - {run: act, method: te, delay: 2, horizons: [4]}
      - {run: act, method: te, delay: 4, horizons: [4]}
      - {run: act_vlash, method: vlash, delay: 0, horizons: [12]}
      - {run: act_vlash, method: vlash, delay: 2, horizons: [12]}
      - {run: act_vlash, method: vlash, delay: 4, horizons: [12]}
      - {run: act_vlash, method: vlash, delay: 6, horizons: [12]}
      - {run: act_vlash, method: vlash, delay: 8, horizons: [12]}
      - {run: act_vlash, method: vlash, delay: 0, horizons: [4]}
      - {run: act_vlash, method: vlash, delay: 2, horizons: [4]}
      - {run: act_vlash, method: vlash, delay: 4, horizons: [4]}
  gated_test:
    # the base and VLASH's finetune rebuilt in the twenty-first session (the earlier runs were not in
    # that checkout; same recipe and seed, not bit-identical): naive, te and VLASH re-measured on them
    note: "issue 28: VLASH's finetune gated on the delay (eval.vlash_from=2: d < 2 answered by the base's naive chunk) beside naive, te and ungated VLASH, all on the rebuilt base, test seeds, 100 episodes"
    eval_seed: test
    episodes: 100
    evals:
      - {run: act_vlash, method: vlash, delay: 0, horizons: [12], overrides: [eval.vlash_from=2], tag: gated}
      - {run: act_vlash, method: vlash, delay: 2, horizons: [12], overrides: [eval.vlash_from=2], tag: gated}
      - {run: act_vlash, method: vlash, delay: 4, horizons: [12], overrides: [eval.vlash_from=2], tag: gated}
      - {run: act_vlash, method: vlash, delay: 6, horizons: [12], overrides: [eval.vlash_from=2], tag: gated}
      - {run: act_vlash, method: vlash, delay: 8, horizons: [12], overrides: [eval.vlash_from=2], tag: gated}
      - {run: act_vlash, method: vlash, delay: 0, horizons: [4], overrides: [eval.vlash_from=2], tag: gated}
      - {run: act_vlash, method: vlash, delay: 2, horizons: [4], overrides: [eval.vlash_from=2], tag: gated}
      - {run: act_vlash, method: vlash, delay: 4, horizons: [4], overrides: [eval.vlash_from=2], tag: gated}
      - {run: act, method: naive, delay: 0, horizons: [12]}
      - {run: act, method: naive, delay: 2, horizons: [12]}
      - {run: act, method: naive, delay: 4, horizons: [12]}
      - {run: act, method: naive, delay: 6, horizons: [12]}
      - {run: act, method: naive, delay: 8, horizons: [12]}
      - {run: act, method: naive, delay: 0, horizons: [4]}
      - {run: act, method: naive, delay: 2, horizons: [4]}
      - {run: act, method: naive, delay: 4, horizons: [4]}
      - {run: act, method: te, delay: 0, horizons: [12]}
      - {run: act, method: te, delay: 2, horizons: [12]}
      - {run: act, method: te, delay: 4, horizons: [12]}
      - {run: act, method: te, delay: 6, horizons: [12]}
      - {run: act, method: te, delay: 8, horizons: [12]}
      - {run: act, method: te, delay: 0, horizons: [4]}
      - {run: act, method: te, delay: 2, horizons: [4]}
      - {run: act, method: te, delay: 4, horizons: [4]}
      - {run: act_vlash, method: vlash, delay: 0, horizons: [12]}
      - {run: act_vlash, method: vlash, delay: 2, horizons: [12]}
      - {run: act_vlash, method: vlash, delay: 4, horizons: [12]}
      - {run: act_vlash, method: vlash, delay: 6, horizons: [12]}
      - {run: act_vlash, method: vlash, delay: 8, horizons: [12]}
      - {run: act_vlash, method: vlash, delay: 0, horizons: [4]}
      - {run: act_vlash, method: vlash, delay: 2, horizons: [4]}
      - {run: act_vlash, method: vlash, delay: 4, horizons: [4]}
