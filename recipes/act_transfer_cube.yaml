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
remac:
  q_max: 8
eval:
  methods: [sync, naive, te, remac]
  horizons: [12]
  delays: [0, 2, 4, 6, 8]
