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
remac:
  q_max: 10
eval:
  methods: [sync, naive, te, remac]
  horizons: [30]
  delays: [0, 5, 10]
