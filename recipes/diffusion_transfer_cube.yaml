# Diffusion policy (DDPM training, DDIM sampling) on bimanual transfer cube, state observations, CPU (d = 0..4, every valid h)
#   remac-ft data generate recipe=diffusion_transfer_cube
#   remac-ft pretrain recipe=diffusion_transfer_cube
#   remac-ft fit recipe=diffusion_transfer_cube
#   remac-ft eval recipe=diffusion_transfer_cube ckpt=runs/diffusion_transfer_cube methods=naive,bid,remac
#   (append smoke=true to any of these for a minutes-long CPU check)
task:
  name: transfer_cube
  obs: state
data:
  episodes: 50
policy:
  type: diffusion
  chunk_size: 16
remac:
  q_max: 4
sampling:
  num_steps: 10
eval:
  methods: [sync, naive, bid, remac]
  horizons: all
  delays: [0, 1, 2, 3, 4]
