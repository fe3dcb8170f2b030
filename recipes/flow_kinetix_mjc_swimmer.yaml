# Flow policy on Kinetix level mjc_swimmer (RTC's benchmark): P = 8, 5 flow steps, small transformer
#   remac-ft kinetix train-expert level=mjc_swimmer seed=0 steps=1007616  (and seed=1; or let fit train them)
#   remac-ft fit recipe=flow_kinetix_mjc_swimmer                         (demos from the experts, base, REMAC, eval)
#   remac-ft eval ckpt=runs/flow_kinetix_mjc_swimmer methods=naive,bid,rtc,remac
#   (append smoke=true for a minutes-long CPU check: two tiny experts, two demos)
# The CPU pilot's second RTC level (docs/results/kinetix.md): of four RTC levels given ~200 k PPO
# steps each, only this one started solving (0.16 at 213 k); seed 0 reached 0.73 at 504 k, but
# seed 1 qualified only between checkpoints there, so the experts train to ~1 M steps (tenth session).
# Its episodes are long (mean 224 steps from the 1 M experts), so 500 demonstrations are ~112 k transitions.
task:
  name: kinetix_mjc_swimmer
  obs: symbolic
  episode_len: 256
data:
  episodes: 500  # ~112 k transitions (mean 224 steps an episode)
kinetix:
  expert_seeds: [0, 1]
  expert_steps: 1007616  # 246 PPO updates of 64 envs x 64 steps (RTC: 65 M; the CPU pilot's budget)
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
