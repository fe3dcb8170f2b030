# The REMAC study of the benchmark: naive vs +LoRA vs REMAC, the ablations, per task and policy
# (benchmarks/results/study_<stage>.json, .md, .png).
#
#   remac-ft study status remac_study                          # every stage's jobs and what is done
#   remac-ft study run remac_study stage=act_tc_curve,act_insertion   # run (or resume) stages
#   remac-ft study run remac_study stage=act_tc_prefix_h4 seeds=0     # only the jobs of training seed 0
#   remac-ft study report remac_study                          # only rebuild JSON / markdown
#
# A stage is a set of rows (a finetuned variant evaluated with one method) over a grid of
# delays at one execution horizon (remac_ft/studies/grid.py): the base policy
# (runs/<recipe>/base; with `base:` a base variant, runs/bench/<recipe>/base_<tag>/base), one
# finetuned variant per (variant, training seed) (runs/bench/<recipe>/.../<variant>_s<seed>/remac,
# base linked in) and one evaluation per (variant, seed, eval overrides), on the evaluation seeds
# eval_seeds(0, episodes) unless eval.seed= says otherwise. Variants are the paper's rows: lora
# (every REMAC switch off: "+LoRA"), mask (+ prefix masking), curric (+ the self-conditioned
# curriculum), remac (+ L_delta, the full method) and single-knob changes of it; QMAX is the
# recipe's remac.q_max. `comparison:` sends rows to method_comparison.json (seeds pooled).
# `command:` is what measured the committed rows (the runner this spec replaced).
note: the REMAC study of the benchmark (naive vs +LoRA vs REMAC, ablations)
finetunes:
  lora: ["remac.prefix_mask=false", "remac.curriculum=false", "remac.delta_loss=false"]
  mask: ["remac.prefix_mask=true", "remac.curriculum=false", "remac.delta_loss=false"]
  curric: ["remac.prefix_mask=true", "remac.curriculum=true", "remac.delta_loss=false"]
  remac: []
  sigma1: ["remac.sigma_schedule=constant", "remac.sigma_value=1.0"]
  sigma0: ["remac.sigma_schedule=constant", "remac.sigma_value=0.0"]
  qmax4: ["remac.q_max=4"]
  qmax2: ["remac.q_max=2"]
  qmin_eq_qmax: ["remac.q_min=QMAX"]
  noisy_prefix: ["remac.prefix_input=noisy"]
  remac_fix: []
  sc_prefix: ["remac.self_cond_rows=prefix"]
  no_anneal: ["remac.anneal_delays=false"]
  long: ["remac.train.max_steps=6000"]
  lora_long: ["remac.prefix_mask=false", "remac.curriculum=false", "remac.delta_loss=false", "remac.train.max_steps=6000"]
  prefix: ["remac.prefix_conditioning=true"]
base_variants:
  short: ["pretrain.max_steps=2000"]
  noqvel: ["task.obs=state_noqvel"]
stages:
  act_tc_curve:
    note: "ACT, transfer cube, h = 12 (the paper's cell), d = 0..8"
    recipe: act_transfer_cube
    horizon: 12
    delays: [0, 1, 2, 3, 4, 5, 6, 7, 8]
    command: python benchmarks/remac_study.py act_tc_curve
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "+LoRA", variant: "lora", method: "remac+naive"}
      - {label: "REMAC", variant: "remac", method: "remac"}
  act_tc_seeds:
    note: "three training seeds of +LoRA and REMAC (the base is one seed)"
    recipe: act_transfer_cube
    horizon: 12
    delays: [4, 6, 8]
    command: python benchmarks/remac_study.py act_tc_seeds
    rows:
      - {label: "REMAC s0", variant: "remac", method: "remac"}
      - {label: "REMAC s1", variant: "remac", method: "remac", seed: 1}
      - {label: "REMAC s2", variant: "remac", method: "remac", seed: 2}
      - {label: "+LoRA s0", variant: "lora", method: "remac+naive"}
      - {label: "+LoRA s1", variant: "lora", method: "remac+naive", seed: 1}
      - {label: "+LoRA s2", variant: "lora", method: "remac+naive", seed: 2}
  act_tc_ablations:
    note: "component rows, sigma schedule and delay interval"
    recipe: act_transfer_cube
    horizon: 12
    delays: [0, 4, 8]
    command: python benchmarks/remac_study.py act_tc_ablations
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "LoRA only", variant: "lora", method: "remac+naive"}
      - {label: "+ prefix mask", variant: "mask", method: "remac"}
      - {label: "+ curriculum", variant: "curric", method: "remac"}
      - {label: "+ L_delta (REMAC)", variant: "remac", method: "remac"}
      - {label: "sigma = 1", variant: "sigma1", method: "remac"}
      - {label: "sigma = 0", variant: "sigma0", method: "remac"}
      - {label: "q_max = 4", variant: "qmax4", method: "remac"}
      - {label: "q_min = q_max = 8", variant: "qmin_eq_qmax", method: "remac"}
  act_tc_h4:
    note: "h = 4: the regime where delay breaks naive async on this task"
    recipe: act_transfer_cube
    horizon: 4
    delays: [0, 1, 2, 3, 4]
    command: python benchmarks/remac_study.py act_tc_h4
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "+LoRA", variant: "lora", method: "remac+naive"}
      - {label: "REMAC", variant: "remac", method: "remac"}
      - {label: "te", variant: "remac", method: "te"}
      - {label: "REMAC q_max = 4", variant: "qmax4", method: "remac"}
  act_tc_noise:
    note: "Gaussian noise (std 0.1) on every executed action (RTC's Kinetix setting)"
    recipe: act_transfer_cube
    horizon: 12
    delays: [0, 4, 8]
    eval_overrides: ["eval.action_noise_std=0.1"]
    command: python benchmarks/remac_study.py act_tc_noise
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "+LoRA", variant: "lora", method: "remac+naive"}
      - {label: "REMAC", variant: "remac", method: "remac"}
  act_tc_noise_mild:
    note: "milder Gaussian action noise (std 0.02 rad, a fifth of act_tc_noise)"
    recipe: act_transfer_cube
    horizon: 12
    delays: [0, 4, 8]
    eval_overrides: ["eval.action_noise_std=0.02"]
    command: python benchmarks/remac_study.py act_tc_noise_mild
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "+LoRA", variant: "lora", method: "remac+naive"}
      - {label: "REMAC", variant: "remac", method: "remac"}
  act_tc_displace:
    note: "every episode: the object moved by up to 5 cm at a random step"
    recipe: act_transfer_cube
    horizon: 12
    delays: [0, 4, 8]
    eval_overrides: ["eval.displace_prob=1.0"]
    command: python benchmarks/remac_study.py act_tc_displace
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "+LoRA", variant: "lora", method: "remac+naive"}
      - {label: "REMAC", variant: "remac", method: "remac"}
  act_tc_short_base:
    note: "base quality: a base pretrained 2000 steps instead of 8000"
    recipe: act_transfer_cube
    horizon: 12
    delays: [0, 4, 8]
    base: short
    command: python benchmarks/remac_study.py act_tc_short_base
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "+LoRA", variant: "lora", method: "remac+naive"}
      - {label: "REMAC", variant: "remac", method: "remac"}
  act_tc_noqvel:
    note: "h = 4 without joint velocities in the observation: is naive's collapse a velocity feedback loop?"
    recipe: act_transfer_cube
    horizon: 4
    delays: [0, 1, 2, 3, 4]
    base: noqvel
    command: python benchmarks/remac_study.py act_tc_noqvel
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "+LoRA", variant: "lora", method: "remac+naive"}
      - {label: "REMAC", variant: "remac", method: "remac"}
      - {label: "te", variant: "remac", method: "te"}
  act_tc_noqvel_h12:
    note: "the paper's cell, base without joint velocities in the observation"
    recipe: act_transfer_cube
    horizon: 12
    delays: [0, 4, 8]
    base: noqvel
    command: python benchmarks/remac_study.py act_tc_noqvel_h12
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "+LoRA", variant: "lora", method: "remac+naive"}
      - {label: "REMAC", variant: "remac", method: "remac"}
  act_tc_no_anneal:
    note: "the first rows of a chunk are trained least under the annealed delay interval"
    recipe: act_transfer_cube
    horizon: 12
    delays: [0, 4, 8]
    command: python benchmarks/remac_study.py act_tc_no_anneal
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "REMAC (annealed interval)", variant: "remac", method: "remac"}
      - {label: "REMAC, whole interval from the start", variant: "no_anneal", method: "remac"}
  act_tc_noqvel_no_anneal:
    note: "h = 4, base without joint velocities: the annealed interval at small d"
    recipe: act_transfer_cube
    horizon: 4
    delays: [0, 1, 2, 3, 4]
    base: noqvel
    command: python benchmarks/remac_study.py act_tc_noqvel_no_anneal
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "REMAC (annealed interval)", variant: "remac", method: "remac"}
      - {label: "REMAC, whole interval from the start", variant: "no_anneal", method: "remac"}
  act_tc_noqvel_noise:
    note: "Gaussian action noise (std 0.01, chosen on eval.seed=1 episodes: the base keeps 0.80 there) on the base without joint velocities"
    recipe: act_transfer_cube
    horizon: 12
    delays: [0, 4, 8]
    eval_overrides: ["eval.action_noise_std=0.01"]
    base: noqvel
    command: python benchmarks/remac_study.py act_tc_noqvel_noise
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "+LoRA", variant: "lora", method: "remac+naive"}
      - {label: "REMAC", variant: "remac", method: "remac"}
  act_tc_long_finetune:
    note: "training length: the finetune twice as long (3000 -> 6000 LoRA steps)"
    recipe: act_transfer_cube
    horizon: 12
    delays: [0, 4, 8]
    command: python benchmarks/remac_study.py act_tc_long_finetune
    rows:
      - {label: "+LoRA, 6000 steps", variant: "lora_long", method: "remac+naive"}
      - {label: "REMAC, 6000 steps", variant: "long", method: "remac"}
  act_insertion:
    note: "ACT, insertion, h = 30, d in {0, 5, 10}"
    recipe: act_insertion
    horizon: 30
    delays: [0, 5, 10]
    command: python benchmarks/remac_study.py act_insertion
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "+LoRA", variant: "lora", method: "remac+naive"}
      - {label: "REMAC", variant: "remac", method: "remac"}
  flow_insertion:
    note: "flow, insertion, h = 8 (flow's chunk is 16 steps: the paper's h = 30 does not fit)"
    recipe: flow_insertion
    horizon: 8
    delays: [0, 2, 4]
    command: python benchmarks/remac_study.py flow_insertion
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "+LoRA", variant: "lora", method: "remac+naive"}
      - {label: "REMAC", variant: "remac", method: "remac"}
      - {label: "REMAC, init noise", variant: "remac", method: "remac", eval_overrides: ["sampling.init=noise"]}
  diffusion_insertion:
    note: "diffusion, insertion, h = 8 (16-step chunk: the paper's h = 30 does not fit)"
    recipe: diffusion_insertion
    horizon: 8
    delays: [0, 2, 4]
    command: python benchmarks/remac_study.py diffusion_insertion
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "+LoRA", variant: "lora", method: "remac+naive"}
      - {label: "REMAC", variant: "remac", method: "remac"}
  flow_tc:
    note: "flow, transfer cube, h = 8"
    recipe: flow_transfer_cube
    horizon: 8
    delays: [0, 2, 4]
    command: python benchmarks/remac_study.py flow_tc
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "+LoRA", variant: "lora", method: "remac+naive"}
      - {label: "REMAC", variant: "remac", method: "remac"}
      - {label: "REMAC, init noise", variant: "remac", method: "remac", eval_overrides: ["sampling.init=noise"]}
  flow_tc_methods:
    note: "flow, transfer cube, h = 8: the other execution methods on the same seeds as flow_tc (remac+bid with init noise is not run: BID costs ~7 s an episode on 2 cores)"
    recipe: flow_transfer_cube
    horizon: 8
    delays: [0, 2, 4]
    command: python benchmarks/remac_study.py flow_tc_methods
    rows:
      - {label: "sync", variant: "remac", method: "sync"}
      - {label: "te", variant: "remac", method: "te"}
      - {label: "bid", variant: "remac", method: "bid"}
      - {label: "rtc", variant: "remac", method: "rtc"}
      - {label: "remac+rtc", variant: "remac", method: "remac+rtc"}
  flow_tc_h4_methods:
    note: "flow, h = 4: sync and te (rtc, remac+rtc in flow_tc_h4_rtc; bid at h = 4 costs ~7 s an episode on 2 cores and has 50-episode cells in the asynchronous-evaluation section)"
    recipe: flow_transfer_cube
    horizon: 4
    delays: [0, 2, 4]
    command: python benchmarks/remac_study.py flow_tc_h4_methods
    rows:
      - {label: "sync", variant: "remac", method: "sync"}
      - {label: "te", variant: "remac", method: "te"}
  flow_tc_h4:
    note: "flow, transfer cube, h = 4: the regime where delay breaks naive async"
    recipe: flow_transfer_cube
    horizon: 4
    delays: [0, 2, 4]
    command: python benchmarks/remac_study.py flow_tc_h4
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "+LoRA", variant: "lora", method: "remac+naive"}
      - {label: "REMAC", variant: "remac", method: "remac"}
      - {label: "REMAC, init noise", variant: "remac", method: "remac", eval_overrides: ["sampling.init=noise"]}
  flow_tc_h4_noqvel:
    note: "flow, h = 4, base without joint velocities: is flow's collapse the velocity feedback too?"
    recipe: flow_transfer_cube
    horizon: 4
    delays: [0, 2, 4]
    base: noqvel
    command: python benchmarks/remac_study.py flow_tc_h4_noqvel
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "+LoRA", variant: "lora", method: "remac+naive"}
      - {label: "REMAC", variant: "remac", method: "remac"}
      - {label: "REMAC, init noise", variant: "remac", method: "remac", eval_overrides: ["sampling.init=noise"]}
      - {label: "te", variant: "remac", method: "te"}
      - {label: "LoRA only, prefix held, init noise", variant: "lora", method: "remac", eval_overrides: ["sampling.init=noise"]}
  flow_tc_h4_noqvel_seeds:
    note: "three training seeds of the flow h = 4 cells without joint velocities"
    recipe: flow_transfer_cube
    horizon: 4
    delays: [0, 2, 4]
    base: noqvel
    command: python benchmarks/remac_study.py flow_tc_h4_noqvel_seeds
    rows:
      - {label: "REMAC s0, init noise", variant: "remac", method: "remac", eval_overrides: ["sampling.init=noise"]}
      - {label: "REMAC s1, init noise", variant: "remac", method: "remac", seed: 1, eval_overrides: ["sampling.init=noise"]}
      - {label: "REMAC s2, init noise", variant: "remac", method: "remac", seed: 2, eval_overrides: ["sampling.init=noise"]}
      - {label: "LoRA only s0, prefix held, init noise", variant: "lora", method: "remac", eval_overrides: ["sampling.init=noise"]}
      - {label: "LoRA only s1, prefix held, init noise", variant: "lora", method: "remac", seed: 1, eval_overrides: ["sampling.init=noise"]}
      - {label: "LoRA only s2, prefix held, init noise", variant: "lora", method: "remac", seed: 2, eval_overrides: ["sampling.init=noise"]}
  flow_tc_h4_ablations:
    note: "flow ablations at h = 4, every row sampled with the prefix held (remac)"
    recipe: flow_transfer_cube
    horizon: 4
    delays: [0, 2, 4]
    command: python benchmarks/remac_study.py flow_tc_h4_ablations
    rows:
      - {label: "LoRA only", variant: "lora", method: "remac", eval_overrides: ["sampling.init=noise"]}
      - {label: "+ prefix mask", variant: "mask", method: "remac", eval_overrides: ["sampling.init=noise"]}
      - {label: "+ curriculum", variant: "curric", method: "remac", eval_overrides: ["sampling.init=noise"]}
      - {label: "+ L_delta (REMAC)", variant: "remac", method: "remac", eval_overrides: ["sampling.init=noise"]}
      - {label: "sigma = 0", variant: "sigma0", method: "remac", eval_overrides: ["sampling.init=noise"]}
      - {label: "sigma = 1", variant: "sigma1", method: "remac", eval_overrides: ["sampling.init=noise"]}
      - {label: "prefix_input = noisy", variant: "noisy_prefix", method: "remac", eval_overrides: ["sampling.init=noise"]}
  flow_tc_h4_hold_prefix:
    note: "control: is REMAC's gain the sampling (prefix held, A^0 = A_p) or the training?"
    recipe: flow_transfer_cube
    horizon: 4
    delays: [0, 2, 4]
    command: python benchmarks/remac_study.py flow_tc_h4_hold_prefix
    rows:
      - {label: "LoRA only, prefix held", variant: "lora", method: "remac"}
      - {label: "REMAC", variant: "remac", method: "remac"}
  flow_tc_h4_rtc:
    note: "flow, h = 4, guided inpainting on the base and on REMAC"
    recipe: flow_transfer_cube
    horizon: 4
    delays: [0, 2, 4]
    command: python benchmarks/remac_study.py flow_tc_h4_rtc
    rows:
      - {label: "rtc", variant: "remac", method: "rtc"}
      - {label: "remac+rtc", variant: "remac", method: "remac+rtc"}
  flow_tc_ablations:
    note: "flow ablations (sampling init = noise, see the flow study for prefix vs noise)"
    recipe: flow_transfer_cube
    horizon: 8
    delays: [0, 4]
    command: python benchmarks/remac_study.py flow_tc_ablations
    rows:
      - {label: "REMAC (clean prefix input)", variant: "remac", method: "remac", eval_overrides: ["sampling.init=noise"]}
      - {label: "REMAC, prefix_input = noisy", variant: "noisy_prefix", method: "remac", eval_overrides: ["sampling.init=noise"]}
      - {label: "REMAC, sigma = 0", variant: "sigma0", method: "remac", eval_overrides: ["sampling.init=noise"]}
      - {label: "REMAC, q_max = 2", variant: "qmax2", method: "remac", eval_overrides: ["sampling.init=noise"]}
  flow_tc_delay_models:
    note: "robustness to the delay estimate (the estimate is what prefix holding and RTC use)"
    recipe: flow_transfer_cube
    horizon: 8
    delays: [2, 4]
    command: python benchmarks/remac_study.py flow_tc_delay_models
    rows:
      - {label: "rtc, fixed", variant: "remac", method: "rtc", eval_overrides: ["eval.delay_model=fixed", "sampling.init=noise"]}
      - {label: "rtc, noisy", variant: "remac", method: "rtc", eval_overrides: ["eval.delay_model=noisy", "sampling.init=noise"]}
      - {label: "rtc, spiky", variant: "remac", method: "rtc", eval_overrides: ["eval.delay_model=spiky", "sampling.init=noise"]}
      - {label: "rtc, window_max", variant: "remac", method: "rtc", eval_overrides: ["eval.delay_model=window_max", "sampling.init=noise"]}
      - {label: "remac, fixed", variant: "remac", method: "remac", eval_overrides: ["eval.delay_model=fixed", "sampling.init=noise"]}
      - {label: "remac, noisy", variant: "remac", method: "remac", eval_overrides: ["eval.delay_model=noisy", "sampling.init=noise"]}
      - {label: "remac, spiky", variant: "remac", method: "remac", eval_overrides: ["eval.delay_model=spiky", "sampling.init=noise"]}
      - {label: "remac, window_max", variant: "remac", method: "remac", eval_overrides: ["eval.delay_model=window_max", "sampling.init=noise"]}
  flow_tc_h4_noqvel_delay_models:
    note: "robustness to the delay estimate where delay hurts the base: flow, h = 4, without joint velocities (naive does not use the estimate; window_max also jitters the true delay)"
    recipe: flow_transfer_cube
    horizon: 4
    delays: [2, 4]
    base: noqvel
    command: python benchmarks/remac_study.py flow_tc_h4_noqvel_delay_models
    rows:
      - {label: "naive, fixed", variant: "remac", method: "naive", eval_overrides: ["eval.delay_model=fixed", "sampling.init=noise"]}
      - {label: "naive, noisy", variant: "remac", method: "naive", eval_overrides: ["eval.delay_model=noisy", "sampling.init=noise"]}
      - {label: "naive, spiky", variant: "remac", method: "naive", eval_overrides: ["eval.delay_model=spiky", "sampling.init=noise"]}
      - {label: "naive, window_max", variant: "remac", method: "naive", eval_overrides: ["eval.delay_model=window_max", "sampling.init=noise"]}
      - {label: "rtc, fixed", variant: "remac", method: "rtc", eval_overrides: ["eval.delay_model=fixed", "sampling.init=noise"]}
      - {label: "rtc, noisy", variant: "remac", method: "rtc", eval_overrides: ["eval.delay_model=noisy", "sampling.init=noise"]}
      - {label: "rtc, spiky", variant: "remac", method: "rtc", eval_overrides: ["eval.delay_model=spiky", "sampling.init=noise"]}
      - {label: "rtc, window_max", variant: "remac", method: "rtc", eval_overrides: ["eval.delay_model=window_max", "sampling.init=noise"]}
      - {label: "remac, fixed", variant: "remac", method: "remac", eval_overrides: ["eval.delay_model=fixed", "sampling.init=noise"]}
      - {label: "remac, noisy", variant: "remac", method: "remac", eval_overrides: ["eval.delay_model=noisy", "sampling.init=noise"]}
      - {label: "remac, spiky", variant: "remac", method: "remac", eval_overrides: ["eval.delay_model=spiky", "sampling.init=noise"]}
      - {label: "remac, window_max", variant: "remac", method: "remac", eval_overrides: ["eval.delay_model=window_max", "sampling.init=noise"]}
  diffusion_tc_ablations:
    note: "diffusion: which REMAC component costs success at d = 0 (every row sampled with the prefix held)"
    recipe: diffusion_transfer_cube
    horizon: 8
    delays: [0, 4]
    command: python benchmarks/remac_study.py diffusion_tc_ablations
    rows:
      - {label: "LoRA only", variant: "lora", method: "remac"}
      - {label: "+ prefix mask", variant: "mask", method: "remac"}
      - {label: "+ curriculum", variant: "curric", method: "remac"}
      - {label: "+ L_delta (REMAC)", variant: "remac", method: "remac"}
      - {label: "sigma = 1", variant: "sigma1", method: "remac"}
  act_tc_cache_fix:
    note: "ACT's REMAC variants were trained before the fix of the self-conditioning cache: does it matter?"
    recipe: act_transfer_cube
    horizon: 12
    delays: [0, 4, 8]
    command: python benchmarks/remac_study.py act_tc_cache_fix
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "REMAC, trained before the A~ cache fix", variant: "remac", method: "remac"}
      - {label: "REMAC, retrained after it", variant: "remac_fix", method: "remac"}
  diffusion_tc_self_cond_rows:
    note: "diffusion: with the eps target, a self-conditioned sample is trained to reproduce A~; self-conditioning only the prefix rows keeps the ground truth in the trained rows"
    recipe: diffusion_transfer_cube
    horizon: 8
    delays: [0, 2, 4]
    command: python benchmarks/remac_study.py diffusion_tc_self_cond_rows
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "REMAC (A~ in every row, SPEC eq. 4)", variant: "remac", method: "remac"}
      - {label: "REMAC, A~ only in the prefix input", variant: "sc_prefix", method: "remac"}
  diffusion_tc_seeds:
    note: "three training seeds of diffusion +LoRA and REMAC (the base is one seed)"
    recipe: diffusion_transfer_cube
    horizon: 8
    delays: [0, 2, 4]
    command: python benchmarks/remac_study.py diffusion_tc_seeds
    rows:
      - {label: "REMAC s0", variant: "remac", method: "remac"}
      - {label: "REMAC s1", variant: "remac", method: "remac", seed: 1}
      - {label: "REMAC s2", variant: "remac", method: "remac", seed: 2}
      - {label: "+LoRA s0", variant: "lora", method: "remac+naive"}
      - {label: "+LoRA s1", variant: "lora", method: "remac+naive", seed: 1}
      - {label: "+LoRA s2", variant: "lora", method: "remac+naive", seed: 2}
  flow_tc_h4_self_cond_rows:
    note: "flow, h = 4, prefix held, init noise: which rows of a self-conditioned sample take A~"
    recipe: flow_transfer_cube
    horizon: 4
    delays: [0, 2, 4]
    command: python benchmarks/remac_study.py flow_tc_h4_self_cond_rows
    rows:
      - {label: "LoRA only", variant: "lora", method: "remac", eval_overrides: ["sampling.init=noise"]}
      - {label: "REMAC (A~ in every row, SPEC eq. 4)", variant: "remac", method: "remac", eval_overrides: ["sampling.init=noise"]}
      - {label: "REMAC, A~ only in the prefix input", variant: "sc_prefix", method: "remac", eval_overrides: ["sampling.init=noise"]}
  act_tc_prefix_h4:
    note: "ACT, h = 4, test episodes (eval.seed=2): REMAC with the decoder's prefix input"
    recipe: act_transfer_cube
    horizon: 4
    delays: [0, 1, 2, 3, 4]
    eval_overrides: ["eval.seed=2"]
    comparison: {"naive": "naive", "te": "te", "REMAC s0": "remac", "REMAC s1": "remac", "REMAC + prefix input s0": "remac_prefix", "REMAC + prefix input s1": "remac_prefix"}
    command: python benchmarks/remac_study.py act_tc_prefix_h4
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "te", variant: "remac", method: "te"}
      - {label: "REMAC s0", variant: "remac", method: "remac"}
      - {label: "REMAC + prefix input s0", variant: "prefix", method: "remac"}
      - {label: "REMAC s1", variant: "remac", method: "remac", seed: 1}
      - {label: "REMAC + prefix input s1", variant: "prefix", method: "remac", seed: 1}
  act_tc_prefix_h12:
    note: "ACT, h = 12, test episodes (eval.seed=2): REMAC with the decoder's prefix input"
    recipe: act_transfer_cube
    horizon: 12
    delays: [0, 2, 4, 6, 8]
    eval_overrides: ["eval.seed=2"]
    comparison: {"naive": "naive", "te": "te", "REMAC s0": "remac", "REMAC s1": "remac", "REMAC + prefix input s0": "remac_prefix", "REMAC + prefix input s1": "remac_prefix"}
    command: python benchmarks/remac_study.py act_tc_prefix_h12
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "te", variant: "remac", method: "te"}
      - {label: "REMAC s0", variant: "remac", method: "remac"}
      - {label: "REMAC + prefix input s0", variant: "prefix", method: "remac"}
      - {label: "REMAC s1", variant: "remac", method: "remac", seed: 1}
      - {label: "REMAC + prefix input s1", variant: "prefix", method: "remac", seed: 1}
  diffusion_tc:
    note: "diffusion, transfer cube, h = 8 (its sampler always starts from noise)"
    recipe: diffusion_transfer_cube
    horizon: 8
    delays: [0, 2, 4]
    command: python benchmarks/remac_study.py diffusion_tc
    rows:
      - {label: "naive", variant: "remac", method: "naive"}
      - {label: "+LoRA", variant: "lora", method: "remac+naive"}
      - {label: "REMAC", variant: "remac", method: "remac"}
