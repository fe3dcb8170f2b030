# ACT on bimanual transfer cube from the top camera (120x160 pixels), for a machine with a GPU
#   remac-ft data generate recipe=act_transfer_cube_pixels
#   remac-ft pretrain recipe=act_transfer_cube_pixels
#   remac-ft fit recipe=act_transfer_cube_pixels
#   remac-ft eval recipe=act_transfer_cube_pixels ckpt=runs/act_transfer_cube_pixels methods=naive,te,remac
#   (on a CPU: add trainer.accelerator=cpu; smoke=true for a quick pipeline check)
task:
  name: transfer_cube
  obs: pixels
  cameras: [top]
  image_size: [120, 160]
data:
  episodes: 50
policy:
  type: act
  chunk_size: 20  # h = 12 with d up to 8 needs P >= 20
  # full-size network (dim 256, 4 layers: the policy defaults) for a GPU
trainer:
  accelerator: auto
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
