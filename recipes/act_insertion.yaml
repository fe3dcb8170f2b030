# ACT on bimanual insertion, state observations, CPU (paper appendix: h = 30, d = 0..10)
#   remac-ft data generate recipe=act_insertion
#   remac-ft pretrain recipe=act_insertion
#   remac-ft fit recipe=act_insertion
#   remac-ft eval recipe=act_insertion ckpt=runs/act_insertion methods=naive,te,remac
#   (append smoke=true to any of these for a minutes-long CPU check)
task:
  name: insertion
  obs: state
data:
  episodes: 50
policy:
  type: act
  chunk_size: 40  # h = 30 with d up to 10 needs P >= 40
  dim: 96            # insertion needs more precision than transfer cube (dim 64 reached 0.26)
  vae_layers: 1
  encoder_layers: 2
  decoder_layers: 1
pretrain:
  max_steps: 12000
  batch_size: 32
  ema: true          # EMA of the weights for the exported policy
  ema_decay: 0.999
  val_every: 1000
  optim:
    lr: 2.0e-4
    warmup_steps: 300
remac:
  q_max: 10
  train:
    max_steps: 3000
    batch_size: 32
    val_every: 500
    optim:
      lr: 5.0e-4
      warmup_steps: 100
eval:
  methods: [sync, naive, te, remac]
  horizons: [30]
  delays: [0, 5, 10]
