# act policy on YOUR robot's dataset (any LeRobot v3 root or HDF5 episode folder; no simulator): judged offline
#   remac-ft data info recipe=act_dataset data.dir=DIR              (checks the dataset; exit 1 if unusable)
#   remac-ft fit recipe=act_dataset data.dir=DIR                    (pretrain, REMAC finetune, offline score)
#   remac-ft fit recipe=act_dataset data.dir=DIR data.keys.action=actions data.keys.state=observation.state
#   remac-ft score ckpt=runs/act_dataset methods=naive,te,remac
#   remac-ft serve ckpt=runs/act_dataset method=remac               (the dataset's layout is the wire spec)
task:
  name: dataset
  obs: state  # pixels: also the video features of data.keys.images (default: all)
data:
  dir: data/my_robot  # your dataset: data.dir=DIR on the command line
  val_fraction: 0.2  # the held-out episodes the offline score uses
policy:
  type: act
  chunk_size: 20
  dim: 64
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
sampling:
  num_steps: 10
eval:
  methods: [naive, te, remac]
  horizons: [12]
  delays: [0, 2, 4, 6, 8]
