# Diffusion policy (DDPM training, DDIM sampling) on transfer cube on a moving platform, multimodal noisy demonstrations (state without joint velocities, CPU; P = 8, d = 0..4, every valid h)
#   remac-ft data generate recipe=diffusion_transfer_cube_dyn
#   remac-ft pretrain recipe=diffusion_transfer_cube_dyn
#   remac-ft fit recipe=diffusion_transfer_cube_dyn
#   remac-ft eval recipe=diffusion_transfer_cube_dyn ckpt=runs/diffusion_transfer_cube_dyn methods=sync,naive,rtc,remac
#   (append smoke=true to any of these for a minutes-long CPU check)
# Delay-sensitive variant (docs/results/delay_sensitive.md; remac_ft/variants/).
task:
  name: transfer_cube_moving
  obs: state_noqvel
data:
  dir: data/transfer_cube_dyn_state
  episodes: 50
  strategies: [ref, high, quick]  # multimodal: one strategy per episode, drawn from its seed
  action_noise_std: 0.02  # Gaussian noise on executed joint actions (rad; grippers in 0-1 units)
policy:
  type: diffusion
  chunk_size: 8
  dim: 96
  num_layers: 3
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
