# Issue 28's Kinetix part: A2C2's per-step correction head on the frozen flow base (method a2c2)
# and on the paper REMAC finetune's chunks (remac+a2c2), beside the rows already measured on the
# same bases (kinetix.json variants s11_one_expert_300_demos / s11_one_expert_400_demos: naive,
# paper REMAC, official, ttrtc, rtc). benchmarks/results/kinetix_peers.json.
#
#   remac-ft study run kinetix_peers stage=swimmer        # the heads (16 epochs, batch 512) + cells
#   remac-ft study run kinetix_peers stage=h17
#   remac-ft study run kinetix_peers stage=swimmer_rtc   # RTC and training-time RTC on the swimmer base
#   remac-ft study run kinetix_peers stage=half_cheetah  # the head on the twelfth session's half_cheetah base
#                                                        # and on its official finetune (remac+a2c2)
#   remac-ft study run kinetix_peers stage=half_cheetah_noise_select   # the head with a2c2.state_noise, validation
#   remac-ft study report kinetix_peers
#
# The head's settings are the paper's (the `a2c2` section's defaults: AdamW 1e-4, wd 1e-3,
# warm-up 500, clip 5, batch 512, 16 epochs), not chosen here. h = 4, 256 rollouts, test seeds.
note: "issue 28: A2C2 (and REMAC + A2C2) on the Kinetix bases of the eleventh session"
runs: runs/kp
episodes: 256
num_envs: 64
bases:
  swimmer_a2c2: {recipe: flow_kinetix_mjc_swimmer, seed: 0, run_dir: runs/flow_kinetix_mjc_swimmer,
                 overrides: [kinetix.expert_seeds=0, kinetix.expert_steps=503808, data.episodes=300],
                 finetune: [remac.method=a2c2]}
  swimmer_remac_a2c2: {recipe: flow_kinetix_mjc_swimmer, seed: 0, run_dir: runs/flow_kinetix_mjc_swimmer,
                       overrides: [kinetix.expert_seeds=0, kinetix.expert_steps=503808, data.episodes=300],
                       finetune: [remac.method=a2c2, a2c2.on=remac]}
  swimmer_ttrtc: {recipe: flow_kinetix_mjc_swimmer, seed: 0, run_dir: runs/kp/swimmer_ttrtc, base_from: swimmer_a2c2,
                  overrides: [kinetix.expert_seeds=0, kinetix.expert_steps=503808, data.episodes=300],
                  finetune: [remac.method=ttrtc]}
  h17_a2c2: {recipe: flow_kinetix_h17_unicycle, seed: 0, run_dir: runs/flow_kinetix_h17_unicycle,
             overrides: [kinetix.expert_seeds=0, data.episodes=400], finetune: [remac.method=a2c2]}
  h17_remac_a2c2: {recipe: flow_kinetix_h17_unicycle, seed: 0, run_dir: runs/flow_kinetix_h17_unicycle,
                   overrides: [kinetix.expert_seeds=0, data.episodes=400], finetune: [remac.method=a2c2, a2c2.on=remac]}
  half_cheetah_a2c2: {recipe: flow_kinetix_mjc_half_cheetah, seed: 0, run_dir: runs/flow_kinetix_mjc_half_cheetah,
                      overrides: [kinetix.expert_seeds=0], finetune: [remac.method=a2c2]}
  # the official finetune's run (RUN/remac is the official preset there): remac+a2c2 on the better reading
  half_cheetah_official_a2c2: {recipe: flow_kinetix_mjc_half_cheetah, seed: 0, run_dir: runs/flow_kinetix_mjc_half_cheetah_official,
                               overrides: [kinetix.expert_seeds=0], finetune: [remac.method=a2c2, a2c2.on=remac]}
  # a2c2 fails on half_cheetah (0.00-0.01): the head with training noise on its state input
  # (a2c2.state_noise, normalized units), chosen on validation seeds
  half_cheetah_a2c2_sn05: {recipe: flow_kinetix_mjc_half_cheetah, seed: 0, run_dir: runs/kp/half_cheetah_a2c2_sn05, base_from: half_cheetah_a2c2,
                           overrides: [kinetix.expert_seeds=0], finetune: [remac.method=a2c2, a2c2.state_noise=0.5]}
  half_cheetah_a2c2_sn2: {recipe: flow_kinetix_mjc_half_cheetah, seed: 0, run_dir: runs/kp/half_cheetah_a2c2_sn2, base_from: half_cheetah_a2c2,
                          overrides: [kinetix.expert_seeds=0], finetune: [remac.method=a2c2, a2c2.state_noise=2.0]}
stages:
  swimmer:
    note: "mjc_swimmer (one expert, 300 demonstrations), h = 4, test seeds"
    eval_seed: test
    evals:
      - {run: swimmer_a2c2, method: a2c2, delay: 0, horizons: [4]}
      - {run: swimmer_a2c2, method: a2c2, delay: 2, horizons: [4]}
      - {run: swimmer_a2c2, method: a2c2, delay: 4, horizons: [4]}
      - {run: swimmer_remac_a2c2, method: "remac+a2c2", delay: 0, horizons: [4]}
      - {run: swimmer_remac_a2c2, method: "remac+a2c2", delay: 2, horizons: [4]}
      - {run: swimmer_remac_a2c2, method: "remac+a2c2", delay: 4, horizons: [4]}
  swimmer_rtc:
    note: "mjc_swimmer: the other peers on the same base (RTC; training-time RTC), h = 4, test seeds"
    eval_seed: test
    evals:
      - {run: swimmer_a2c2, method: rtc, delay: 0, horizons: [4]}
      - {run: swimmer_a2c2, method: rtc, delay: 2, horizons: [4]}
      - {run: swimmer_a2c2, method: rtc, delay: 4, horizons: [4]}
      - {run: swimmer_ttrtc, method: ttrtc, delay: 0, horizons: [4]}
      - {run: swimmer_ttrtc, method: ttrtc, delay: 2, horizons: [4]}
      - {run: swimmer_ttrtc, method: ttrtc, delay: 4, horizons: [4]}
  h17:
    note: "h17_unicycle (one expert, 400 demonstrations), h = 4, test seeds"
    eval_seed: test
    evals:
      - {run: h17_a2c2, method: a2c2, delay: 0, horizons: [4]}
      - {run: h17_a2c2, method: a2c2, delay: 2, horizons: [4]}
      - {run: h17_a2c2, method: a2c2, delay: 4, horizons: [4]}
      - {run: h17_remac_a2c2, method: "remac+a2c2", delay: 0, horizons: [4]}
      - {run: h17_remac_a2c2, method: "remac+a2c2", delay: 2, horizons: [4]}
      - {run: h17_remac_a2c2, method: "remac+a2c2", delay: 4, horizons: [4]}
  half_cheetah:
    note: "mjc_half_cheetah (one expert, 1500 demonstrations): a2c2 on the base, remac+a2c2 on the official finetune, h = 4, test seeds"
    eval_seed: test
    evals:
      - {run: half_cheetah_a2c2, method: a2c2, delay: 0, horizons: [4]}
      - {run: half_cheetah_a2c2, method: a2c2, delay: 2, horizons: [4]}
      - {run: half_cheetah_a2c2, method: a2c2, delay: 4, horizons: [4]}
      - {run: half_cheetah_official_a2c2, method: "remac+a2c2", delay: 0, horizons: [4]}
      - {run: half_cheetah_official_a2c2, method: "remac+a2c2", delay: 2, horizons: [4]}
      - {run: half_cheetah_official_a2c2, method: "remac+a2c2", delay: 4, horizons: [4]}
  half_cheetah_noise_select:
    note: "mjc_half_cheetah: a2c2 without and with training noise on the head's state input (0.5, 2.0), h = 4, d = 0 and 4, validation seeds"
    eval_seed: validation
    evals:
      - {run: half_cheetah_a2c2, method: naive, delay: 0, horizons: [4]}
      - {run: half_cheetah_a2c2, method: naive, delay: 4, horizons: [4]}
      - {run: half_cheetah_a2c2, method: a2c2, delay: 0, horizons: [4]}
      - {run: half_cheetah_a2c2, method: a2c2, delay: 4, horizons: [4]}
      - {run: half_cheetah_a2c2_sn05, method: a2c2, delay: 0, horizons: [4]}
      - {run: half_cheetah_a2c2_sn05, method: a2c2, delay: 4, horizons: [4]}
      - {run: half_cheetah_a2c2_sn2, method: a2c2, delay: 0, horizons: [4]}
      - {run: half_cheetah_a2c2_sn2, method: a2c2, delay: 4, horizons: [4]}
