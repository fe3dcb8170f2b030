# Diffusion policy (DDPM training, DDIM sampling) on bimanual insertion, state observations, CPU (d = 0..4, every valid h)
#   remac-ft data generate recipe=diffusion_insertion
#   remac-ft pretrain recipe=diffusion_insertion
#   remac-ft fit recipe=diffusion_insertion
#   remac-ft eval recipe=diffusion_insertion ckpt=runs/diffusion_insertion methods=naive,bid,remac
#   (append smoke=true to any of these for a minutes-long CPU check)
task:
  name: insertion
  obs: state
data:
  episodes: 50
policy:
  type: diffusion
  chunk_size: 16
  dim: 96
  num_layers: 3
pretrain:
  max_steps: 10000
  batch_size: 32
  val_every: 1000
  optim:
    lr: 3.0e-4
    warmup_steps: 300
remac:
  q_max: 4
  train:
    max_steps: 3000
    batch_size: 32
    val_every: 500
    optim:
      lr: 5.0e-4
      warmup_steps: 100
sampling:
  num_steps: 10
eval:
  methods: [sync, naive, bid, remac]
  horizons: [4, 8, 12]  # `horizons=all` sweeps every valid h
  delays: [0, 1, 2, 3, 4]
