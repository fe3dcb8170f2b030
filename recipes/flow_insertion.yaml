# Flow-matching policy on bimanual insertion, state observations, CPU (d = 0..4, every valid h)
#   remac-ft data generate recipe=flow_insertion
#   remac-ft pretrain recipe=flow_insertion
#   remac-ft fit recipe=flow_insertion
#   remac-ft eval recipe=flow_insertion ckpt=runs/flow_insertion methods=naive,rtc,remac
#   (append smoke=true to any of these for a minutes-long CPU check)
task:
  name: insertion
  obs: state
data:
  episodes: 50
policy:
  type: flow
  chunk_size: 16
remac:
  q_max: 4
sampling:
  num_steps: 10
eval:
  methods: [sync, naive, bid, rtc, remac]
  horizons: all
  delays: [0, 1, 2, 3, 4]
