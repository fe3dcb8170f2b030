# Issue 28's ALOHA measurement: the strongest current peers (A2C2's per-step correction, VLASH's
# offset training) and the remac-ft stacks against every method of the comparison, on the flow
# and diffusion delay-sensitive variants (3 training seeds, 100 episodes a cell, every valid h).
# Rows go to method_comparison.json beside the comparison's (their own stages).
#
#   remac-ft study status peers
#   remac-ft study run peers stage=flow_select           # validation seeds: auto's candidates
#   remac-ft study run peers stage=flow_peers_select     # validation seeds: the heads, VLASH (auto's choice: both)
#   remac-ft study run peers stage=flow_peers jobs=2
#
# The methods a2c2, vlash, remac+a2c2, ttrtc+a2c2 and the finetune keys remac.method=a2c2 (the
# head on the base's chunks: RUN/a2c2/base), remac.method=vlash (RUN/vlash) and remac.a2c2=true
# (after a remac or ttrtc finetune, the head on its chunks: RUN/a2c2/<method>) are issue 28's
# implementation (remac_ft/a2c2, remac_ft/vlash; docs/design.md "Peers under delay").
note: issue 28, ALOHA part — A2C2, VLASH and remac-ft's stacks against the comparison's methods
uses: method_comparison  # its bases, setups (flow, diffusion), finetunes and row sets
runs: runs/mc  # the comparison's finetunes are shared, not retrained
episodes: 100
num_envs: 15
finetunes:
  a2c2: [remac.method=a2c2]  # the residual head on the frozen base's chunks
  vlash: [remac.method=vlash]  # training-time offsets (ALOHA: absolute joint targets)
  # remac-ft's variant of VLASH's input: the measured qpos moved by the committed displacement
  vlash_delta: [remac.method=vlash, remac.vlash_state=delta]
  best_a2c2: [remac.preset=best, remac.anneal_delays=true, remac.a2c2=true]  # the head on REMAC's chunks
  ttrtc_a2c2: [remac.method=ttrtc, remac.preset=paper, remac.a2c2=true]  # the head on ttrtc's chunks
  # remac-ft's stack of training-time RTC and VLASH's input: the committed prefix held (clean
  # rows), and for d > 0 the joint position := its last row (remac.state_input; remac_ft/vlash)
  ttrtc_vlash: [remac.method=ttrtc, remac.preset=paper, remac.state_input=committed]
row_sets:
  new_peers:
    - {method: a2c2, harness: a2c2, finetune: a2c2, delays: [0, 1, 2, 3, 4]}
    - {method: vlash, harness: vlash, finetune: vlash, delays: [0, 1, 2, 3, 4]}
    - {method: "remac+a2c2", harness: "remac+a2c2", finetune: best_a2c2, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4]}
    - {method: "ttrtc+a2c2", harness: "ttrtc+a2c2", finetune: ttrtc_a2c2, delays: [0, 1, 2, 3, 4]}
  stacks:
    - {method: "ttrtc+vlash", harness: ttrtc, finetune: ttrtc_vlash, delays: [0, 1, 2, 3, 4]}
  # VLASH's finetune gated on the delay (eval.vlash_from=2): d < 2 answered by the base (naive)
  gated:
    - {method: vlash_gated, harness: vlash, finetune: vlash, sampling: [eval.vlash_from=2], delays: [0, 1, 2, 3, 4]}
  # `remac.preset=auto`'s choice on this variant (`reports.select` over the validation stages,
  # benchmarks/results/peers_select.json: vlash_gated), reported under its own name: the same
  # finetune and keys, so the same cells on disk (no evaluation of its own)
  auto:
    - {method: auto, harness: vlash, finetune: vlash, sampling: [eval.vlash_from=2], delays: [0, 1, 2, 3, 4]}
stages:
  # auto's candidates without the head (paper, best, official, ttrtc; +LoRA and the peers cut for
  # the CPU), all on the seed-0 base at the select stage's validation cells; their evaluations on
  # disk are also the simulator side of issue 31's offline-vs-simulator figure
  # (benchmarks/offline_vs_sim.py pairs them with `remac-ft score` of the same checkpoints)
  flow_select:
    note: "auto's candidates (no head) on the seed-0 flow base, validation seeds"
    setup: flow
    seeds: [0]
    eval_seed: validation
    # 50 episodes a cell and no (0, 8) cell (h = P: every method starts from noise), for the CPU
    episodes: 50
    cells: [[0, 2], [0, 4], [1, 1], [2, 2], [2, 4], [3, 3], [4, 4]]
    results: own
    rows:
      - {method: remac_best, harness: remac, finetune: best_anneal, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4]}
      - {method: remac_official, harness: remac, finetune: official, sampling: [sampling.init=prefix], delays: [0, 1, 2, 3, 4]}
      # the official finetune sampled from noise (best's start) instead of the released A^0 = A_p
      - {method: "remac_official+init_noise", harness: remac, finetune: official, sampling: [sampling.init=noise], delays: [0, 1, 2, 3, 4]}
      - {method: remac, harness: remac, finetune: paper, sampling: [sampling.init=prefix], delays: [0, 1, 2, 3, 4]}
      - {method: ttrtc, harness: ttrtc, finetune: ttrtc, delays: [0, 1, 2, 3, 4]}
      - {method: naive, harness: naive}
      - {method: sync, harness: sync, delays: [0]}
  # issue 28's new peers and the head stacks at the same cells (auto's choice: both stages' rows)
  flow_peers_select:
    note: "issue 28's candidates on the seed-0 flow base, validation seeds (auto chooses over these and flow_select's)"
    setup: flow
    seeds: [0]
    eval_seed: validation
    cells: [[0, 2], [0, 4], [0, 8], [1, 1], [2, 2], [2, 4], [3, 3], [4, 4]]
    results: own
    rows:
      - new_peers
      # VLASH with the measured position kept (remac.vlash_state=delta): a candidate, on
      # validation seeds first (docs/results/peers_a2c2.md)
      - {method: vlash_delta, harness: vlash, finetune: vlash_delta, delays: [0, 1, 2, 3, 4]}
      - stacks
      - gated
  flow_peers:
    note: "A2C2, VLASH and the stacks on the calibrated flow variant, training seeds 0-2, test seeds"
    setup: flow
    seeds: [0, 1, 2]
    eval_seed: test
    rows: [new_peers, gated, auto]
  diffusion_peers:
    note: "A2C2, VLASH and the stacks on the calibrated variant with the diffusion base, training seeds 0-2, test seeds"
    setup: diffusion
    seeds: [0, 1, 2]
    eval_seed: test
    rows: [new_peers, gated]
reports:
  # auto's rule (remac.preset=auto) over both validation stages: its choice at the recipe's scale,
  # written to benchmarks/results/peers_select.json by `remac-ft study report peers`
  select: {stages: [flow_select, flow_peers_select]}
  # issue 28: the best method at the largest d >= every peer - 0.01, and >= naive - 0.02 at every d
  targets: {method: vlash_gated, at_d: 4, sync_as: naive,
            peers: {naive: -0.01, te: -0.01, bid: -0.01, rtc: -0.01, ttrtc: -0.01, a2c2: -0.01, vlash: -0.01},
            every_d: {peer: naive, slack: 0.02}}
