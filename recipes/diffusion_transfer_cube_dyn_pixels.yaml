# Diffusion policy (DDPM training, DDIM sampling) on transfer cube on a moving platform, multimodal noisy demonstrations (from the top camera (120x160 pixels), for a machine with a GPU; P = 8, d = 0..4, every valid h)
#   remac-ft data generate recipe=diffusion_transfer_cube_dyn_pixels
#   remac-ft pretrain recipe=diffusion_transfer_cube_dyn_pixels
#   remac-ft fit recipe=diffusion_transfer_cube_dyn_pixels
#   remac-ft eval recipe=diffusion_transfer_cube_dyn_pixels ckpt=runs/diffusion_transfer_cube_dyn_pixels methods=sync,naive,rtc,remac
#   (on a CPU: add trainer.accelerator=cpu; smoke=true for a quick pipeline check)
# Delay-sensitive variant (docs/results/delay_sensitive.md; remac_ft/variants/).
# Pixels show no velocity: the policy sees only qpos and one frame (no frame stacking).
task:
  name: transfer_cube_moving
  obs: pixels
  cameras: [top]
  image_size: [120, 160]
data:
  dir: data/transfer_cube_dyn_pixels
  episodes: 50
  strategies: [ref, high, quick]  # multimodal: one strategy per episode, drawn from its seed
  action_noise_std: 0.02  # Gaussian noise on executed joint actions (rad; grippers in 0-1 units)
policy:
  type: diffusion
  chunk_size: 8
  # full-size network (the policy defaults) for a GPU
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
  preset: best  # diffusion's own validation choice: REMAC's training terms off, the prefix held (docs/results/method_comparison.md); remac.preset=paper: the paper's REMAC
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
  methods: [sync, naive, te, bid, rtc, remac]
  horizons: all  # every valid h per d (SPEC section 8: h from max(1, d) to P - d)
  delays: [0, 1, 2, 3, 4]
  action_noise_std: 0.02  # the same execution noise as the demonstrations
