# Issue 26's Kinetix measurement at RTC's h sweep: naive, RTC, training-time RTC, the paper's REMAC
# and the authors' (official) on the three RTC levels' current bases, d = 0 at every h = 1..8 (the
# mean over h, as the paper reports it), d = 1..4 at h = 4 (d = 4 has h = 4 only: h <= P - d, P = 8).
# On h17_unicycle and mjc_swimmer only naive and official are swept (the CPU budget of one session).
# The h = 4 cells at d = 0/2/4 measured before (kinetix.json, kinetix_peers.json) are not rerun,
# except inside the d = 0 sweep. benchmarks/results/kinetix_sweep.json.
#
#   remac-ft study status kinetix_sweep
#   remac-ft study run kinetix_sweep stage=half_cheetah jobs=2   # + the level's ttrtc finetune
#   remac-ft study run kinetix_sweep stage=h17 jobs=2
#   remac-ft study run kinetix_sweep stage=swimmer jobs=2
#   remac-ft study run kinetix_sweep stage=h17_peers       # RTC, ttrtc, paper on h17 over h = 1..8
#   remac-ft study report kinetix_sweep
#
# The runs are the twelfth session's (half_cheetah: one expert 1 M steps, 1500 demonstrations) and
# the eleventh's (swimmer: one expert, 300; h17: one expert, 400); the official finetunes use each
# level's released settings (docs/results/official_remac.md). Test seeds, 256 rollouts a cell;
# nothing is chosen on these figures.
note: "issue 26: the five methods over RTC's h sweep on the three Kinetix levels (current bases)"
runs: runs/ksw
episodes: 256
num_envs: 64
bases:
  half_cheetah: {recipe: flow_kinetix_mjc_half_cheetah, seed: 0, run_dir: runs/flow_kinetix_mjc_half_cheetah, overrides: [kinetix.expert_seeds=0]}
  half_cheetah_official: {recipe: flow_kinetix_mjc_half_cheetah, seed: 0, run_dir: runs/flow_kinetix_mjc_half_cheetah_official, base_from: half_cheetah,
    overrides: [kinetix.expert_seeds=0],
    finetune: [remac.preset=official, remac.anneal_delays=false, remac.sigma_value=0.6, remac.sigma_warmup=0.125, remac.sigma_hold=0.15, remac.sigma_final=0.03, remac.train.optim.lr=3e-4, remac.train.optim.warmup_steps=0]}
  half_cheetah_ttrtc: {recipe: flow_kinetix_mjc_half_cheetah, seed: 0, run_dir: runs/ksw/half_cheetah_ttrtc, base_from: half_cheetah,
    overrides: [kinetix.expert_seeds=0], finetune: [remac.method=ttrtc]}
  h17: {recipe: flow_kinetix_h17_unicycle, seed: 0, run_dir: runs/flow_kinetix_h17_unicycle, overrides: [kinetix.expert_seeds=0, data.episodes=400]}
  h17_official: {recipe: flow_kinetix_h17_unicycle, seed: 0, run_dir: runs/flow_kinetix_h17_unicycle_official, base_from: h17,
    overrides: [kinetix.expert_seeds=0, data.episodes=400],
    finetune: [remac.preset=official, remac.sigma_schedule=constant, remac.sigma_value=1, remac.train.optim.lr=3e-4, remac.train.optim.warmup_steps=0]}
  swimmer: {recipe: flow_kinetix_mjc_swimmer, seed: 0, run_dir: runs/flow_kinetix_mjc_swimmer, overrides: [kinetix.expert_seeds=0, kinetix.expert_steps=503808, data.episodes=300]}
  swimmer_official: {recipe: flow_kinetix_mjc_swimmer, seed: 0, run_dir: runs/flow_kinetix_mjc_swimmer_official, base_from: swimmer,
    overrides: [kinetix.expert_seeds=0, kinetix.expert_steps=503808, data.episodes=300],
    finetune: [remac.preset=official, remac.sigma_schedule=constant, remac.sigma_value=1, remac.train.optim.lr=3e-4, remac.train.optim.warmup_steps=0]}
stages:
  half_cheetah:
    note: "half_cheetah: d = 0 over h = 1..8 and d = 1..4 at h = 4 (test seeds)"
    eval_seed: test
    evals:
      - {run: half_cheetah, method: naive, delay: 0, horizons: [1, 2, 3, 4, 5, 6, 7, 8]}
      - {run: half_cheetah, method: rtc, delay: 0, horizons: [1, 2, 3, 4, 5, 6, 7, 8]}
      - {run: half_cheetah_ttrtc, method: ttrtc, delay: 0, horizons: [1, 2, 3, 4, 5, 6, 7, 8]}
      - {run: half_cheetah, method: remac, delay: 0, horizons: [1, 2, 3, 4, 5, 6, 7, 8]}
      - {run: half_cheetah_official, method: remac, delay: 0, horizons: [1, 2, 3, 4, 5, 6, 7, 8]}
      - {run: half_cheetah, method: naive, delay: 1, horizons: [4]}
      - {run: half_cheetah, method: naive, delay: 3, horizons: [4]}
      - {run: half_cheetah, method: rtc, delay: 1, horizons: [4]}
      - {run: half_cheetah, method: rtc, delay: 2, horizons: [4]}
      - {run: half_cheetah, method: rtc, delay: 3, horizons: [4]}
      - {run: half_cheetah, method: rtc, delay: 4, horizons: [4]}
      - {run: half_cheetah_ttrtc, method: ttrtc, delay: 1, horizons: [4]}
      - {run: half_cheetah_ttrtc, method: ttrtc, delay: 2, horizons: [4]}
      - {run: half_cheetah_ttrtc, method: ttrtc, delay: 3, horizons: [4]}
      - {run: half_cheetah_ttrtc, method: ttrtc, delay: 4, horizons: [4]}
      - {run: half_cheetah, method: remac, delay: 1, horizons: [4]}
      - {run: half_cheetah, method: remac, delay: 3, horizons: [4]}
      - {run: half_cheetah_official, method: remac, delay: 1, horizons: [4]}
      - {run: half_cheetah_official, method: remac, delay: 3, horizons: [4]}
  h17:
    note: "h17: naive and official, d = 0 over h = 1..8 and d = 1, 3 at h = 4 (test seeds; the other methods have d = 0/2/4 at h = 4)"
    eval_seed: test
    evals:
      - {run: h17, method: naive, delay: 0, horizons: [1, 2, 3, 4, 5, 6, 7, 8]}
      - {run: h17_official, method: remac, delay: 0, horizons: [1, 2, 3, 4, 5, 6, 7, 8]}
      - {run: h17, method: naive, delay: 1, horizons: [4]}
      - {run: h17, method: naive, delay: 3, horizons: [4]}
      - {run: h17_official, method: remac, delay: 1, horizons: [4]}
      - {run: h17_official, method: remac, delay: 3, horizons: [4]}
  swimmer:
    note: "swimmer: naive and official, d = 0 over h = 1..8 and d = 1, 3 at h = 4 (test seeds; the other methods have d = 0/2/4 at h = 4)"
    eval_seed: test
    evals:
      - {run: swimmer, method: naive, delay: 0, horizons: [1, 2, 3, 4, 5, 6, 7, 8]}
      - {run: swimmer_official, method: remac, delay: 0, horizons: [1, 2, 3, 4, 5, 6, 7, 8]}
      - {run: swimmer, method: naive, delay: 1, horizons: [4]}
      - {run: swimmer, method: naive, delay: 3, horizons: [4]}
      - {run: swimmer_official, method: remac, delay: 1, horizons: [4]}
      - {run: swimmer_official, method: remac, delay: 3, horizons: [4]}
  half_cheetah_stack_select:
    note: "half_cheetah: the official finetune sampled with RTC's guidance (remac+rtc) against official and RTC alone, h = 4, d = 0 and 4, validation seeds (naive: kinetix_peers half_cheetah_noise_select, 0.91 / 0.19)"
    eval_seed: validation
    evals:
      - {run: half_cheetah_official, method: "remac+rtc", delay: 0, horizons: [4]}
      - {run: half_cheetah_official, method: "remac+rtc", delay: 4, horizons: [4]}
      - {run: half_cheetah_official, method: remac, delay: 0, horizons: [4]}
      - {run: half_cheetah_official, method: remac, delay: 4, horizons: [4]}
      - {run: half_cheetah, method: rtc, delay: 0, horizons: [4]}
      - {run: half_cheetah, method: rtc, delay: 4, horizons: [4]}
  h17_peers:
    note: "h17: RTC, training-time RTC and the paper's REMAC, d = 0 over h = 1..8 (test seeds; their d = 0/2/4 at h = 4 are in kinetix.json)"
    eval_seed: test
    evals:
      - {run: h17, method: rtc, delay: 0, horizons: [1, 2, 3, 4, 5, 6, 7, 8]}
      - {run: h17, method: ttrtc, delay: 0, horizons: [1, 2, 3, 4, 5, 6, 7, 8]}
      - {run: h17, method: remac, delay: 0, horizons: [1, 2, 3, 4, 5, 6, 7, 8]}
