# ACT on bimanual transfer cube, state observations, CPU (paper appendix: h = 12, d = 0..8)
#   remac-ft data generate recipe=act_transfer_cube
#   remac-ft pretrain recipe=act_transfer_cube
#   remac-ft fit recipe=act_transfer_cube
#   remac-ft eval recipe=act_transfer_cube ckpt=runs/act_transfer_cube methods=naive,te,remac
#   (append smoke=true to any of these for a minutes-long CPU check)
task:
  name: transfer_cube
  obs: state
data:
  episodes: 50
policy:
  type: act
  chunk_size: 20  # h = 12 with d up to 8 needs P >= 20
  dim: 64            # small enough for 2 CPU cores; state observations need no more
  vae_layers: 1
  encoder_layers: 2
  decoder_layers: 1
pretrain:
  max_steps: 8000
  batch_size: 32
  val_every: 1000
  optim:
    lr: 2.0e-4
    warmup_steps: 300
remac:
  q_max: 8
  train:
    max_steps: 3000
    batch_size: 32
    val_every: 500
    optim:
      lr: 5.0e-4
      warmup_steps: 100
eval:
  methods: [sync, naive, te, remac]
  horizons: [12]
  delays: [0, 2, 4, 6, 8]
