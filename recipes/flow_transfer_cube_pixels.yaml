# Flow-matching policy on bimanual transfer cube from the top camera (120x160 pixels), for a machine with a GPU
#   remac-ft data generate recipe=flow_transfer_cube_pixels
#   remac-ft pretrain recipe=flow_transfer_cube_pixels
#   remac-ft fit recipe=flow_transfer_cube_pixels
#   remac-ft eval recipe=flow_transfer_cube_pixels ckpt=runs/flow_transfer_cube_pixels methods=naive,rtc,remac
#   (on a CPU: add trainer.accelerator=cpu; smoke=true for a quick pipeline check)
task:
  name: transfer_cube
  obs: pixels
  cameras: [top]
  image_size: [120, 160]
data:
  episodes: 50
policy:
  type: flow
  chunk_size: 16
  # full-size network (dim 256, 4 layers: the policy defaults) for a GPU
trainer:
  accelerator: auto
pretrain:
  max_steps: 8000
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
eval:
  methods: [sync, naive, bid, rtc, remac]
  horizons: [4, 8, 12]  # `horizons=all` sweeps every valid h
  delays: [0, 1, 2, 3, 4]
