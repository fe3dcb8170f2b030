# Flow policy on Kinetix level h17_unicycle (RTC's benchmark): P = 8, 5 flow steps, small transformer
#   remac-ft kinetix train-expert level=h17_unicycle seed=0 steps=503808   (and seed=1; or let fit train them)
#   remac-ft fit recipe=flow_kinetix_h17_unicycle                         (demos from the experts, base, REMAC, eval)
#   remac-ft eval ckpt=runs/flow_kinetix_h17_unicycle methods=naive,bid,rtc,remac
#   (append smoke=true for a minutes-long CPU check: two tiny experts, two demos)
# The CPU pilot's RTC level (docs/results/kinetix.md): PPO solves it within 0.5 M steps here
# (seed 0 1.00 at 307 k). Its demonstrations run 52-256 steps (mean 134), so 3000 of them are
# ~400 k transitions, four times the pilot's ~100 k (750 would do; 3000 is what the pilot ran).
# Its full evaluation (24 cells a method at 256 rollouts) takes ~30 min a method on one core here;
# the pilot ran it a delay at a time (eval.delays=D, out=RUN/eval_<D>) and pooled the folders with
# `python benchmarks/kinetix_pilot.py policy --run RUN --eval-dir A,B,...`.
task:
  name: kinetix_h17_unicycle
  obs: symbolic
  episode_len: 256
data:
  episodes: 3000  # ~400 k transitions (mean 134 steps an episode)
kinetix:
  expert_seeds: [0, 1]
  expert_steps: 503808  # 123 PPO updates of 64 envs x 64 steps (RTC: 65 M; the CPU pilot's budget)
  min_solve_rate: 0.65
  noise_std: 0.1
policy:
  type: flow
  chunk_size: 8
  dim: 64
  num_layers: 2
  num_heads: 4
pretrain:
  max_steps: 10000
  batch_size: 64
  val_every: 1000
  optim:
    lr: 3.0e-4
    warmup_steps: 300
remac:
  q_max: 4
  train:
    max_steps: 3000
    batch_size: 64
    val_every: 500
    optim:
      lr: 5.0e-4
      warmup_steps: 100
sampling:
  num_steps: 5
eval:
  episodes: 256
  methods: [naive, bid, rtc, remac]
  delays: [0, 1, 2, 3, 4]
  horizons: all  # RTC's sweep: every h from max(1, d) to P - d
  action_noise_std: 0.1  # RTC's noise on executed actions (the executor adds it)
  stop_on_success: true
  num_envs: 64
  workers: 0
