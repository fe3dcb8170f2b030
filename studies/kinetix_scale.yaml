# Issue 27's plan: three of RTC's Kinetix levels at (close to) the released code's scale, each a
# pipeline of jobs: PPO experts (4 seeds x 65.5 M env steps, the released length; resumable),
# demonstrations from their mixture (>= 1 M transitions), an MLP-Mixer base of the released
# sizes (policy.backbone=mixer, dim 256, 4 blocks) at 8 M samples (15,625 steps at batch 512, a
# quarter of the released 63 k) with EMA, the paper's, the authors' (official) and training-time
# RTC's finetunes at the same 8 M samples, and RTC's evaluation: 256 rollouts a cell, d = 0..4,
# every h from max(1, d) to P - d (P = 8), test seeds. benchmarks/results/kinetix_scale_<level>.json.
#
#   remac-ft study status kinetix_scale
#   remac-ft study run kinetix_scale stage=h17_unicycle jobs=16            # a level, end to end
#   remac-ft study run kinetix_scale executor=ray address=auto gpus=1      # on a cluster
#
# Not run here: ~520 CPU-hours a level on this machine (experts ~330, base ~70 at the released
# 63 k steps, finetunes ~120; benchmarks/results/kinetix_costs.json, docs/results/kinetix.md
# "Cost plan"). The experts go to runs/kinetix_experts_scale/ (the pilot's 0.5-1 M-step experts
# in runs/kinetix_experts/ are left as they are). Demonstration counts are for >= 1 M transitions
# at the pilot's mean episode lengths (h17 134 steps, swimmer 224, half cheetah 95) with margin
# for better experts solving sooner; `remac-ft data info DIR` counts the transitions recorded.
note: "issue 27: h17_unicycle, mjc_swimmer, mjc_half_cheetah at the released scale (4 experts x 65.5 M, >= 1 M transitions, mixer base 8 M samples)"
runs: runs/ks
episodes: 256
num_envs: 64
kinetix:
  h17_unicycle: {recipe: flow_kinetix_h17_unicycle, expert_seeds: [0, 1, 2, 3], expert_steps: 65536000,
                 experts_dir: runs/kinetix_experts_scale/h17_unicycle, data_dir: data/kinetix_scale_h17_unicycle,
                 episodes: 10000}  # ~1.3 M transitions at 134 steps an episode
  mjc_swimmer: {recipe: flow_kinetix_mjc_swimmer, expert_seeds: [0, 1, 2, 3], expert_steps: 65536000,
                experts_dir: runs/kinetix_experts_scale/mjc_swimmer, data_dir: data/kinetix_scale_mjc_swimmer,
                episodes: 5000}  # ~1.1 M at 224
  mjc_half_cheetah: {recipe: flow_kinetix_mjc_half_cheetah, expert_seeds: [0, 1, 2, 3], expert_steps: 65536000,
                     experts_dir: runs/kinetix_experts_scale/mjc_half_cheetah,
                     data_dir: data/kinetix_scale_mjc_half_cheetah, episodes: 15000}  # ~1.4 M at 95
# the mixer base of the released sizes, 8 M samples, EMA weights saved
bases:
  h17_unicycle_mixer: {recipe: flow_kinetix_h17_unicycle, seed: 0, run_dir: runs/ks/h17_unicycle_mixer, kinetix: h17_unicycle,
                       overrides: &mixer [policy.backbone=mixer, policy.dim=256, policy.num_layers=4, pretrain.batch_size=512,
                                          pretrain.max_steps=15625, pretrain.val_every=1000, pretrain.ema=true]}
  mjc_swimmer_mixer: {recipe: flow_kinetix_mjc_swimmer, seed: 0, run_dir: runs/ks/mjc_swimmer_mixer, kinetix: mjc_swimmer,
                      overrides: *mixer}
  mjc_half_cheetah_mixer: {recipe: flow_kinetix_mjc_half_cheetah, seed: 0, run_dir: runs/ks/mjc_half_cheetah_mixer,
                           kinetix: mjc_half_cheetah, overrides: *mixer}
# the finetunes' sizes (8 M samples, as the base); noise: the recipes' 0.1 on executed actions
setups:
  h17_unicycle: {policy: flow, recipe: flow_kinetix_h17_unicycle, bases: {0: h17_unicycle_mixer}, runs: h17_unicycle,
                 noise: 0.1, task: kinetix_h17_unicycle, variant: mixer_scale, chunk: 8,
                 overrides: &finetune [remac.train.batch_size=512, remac.train.max_steps=15625, remac.train.val_every=1000]}
  mjc_swimmer: {policy: flow, recipe: flow_kinetix_mjc_swimmer, bases: {0: mjc_swimmer_mixer}, runs: mjc_swimmer,
                noise: 0.1, task: kinetix_mjc_swimmer, variant: mixer_scale, chunk: 8, overrides: *finetune}
  mjc_half_cheetah: {policy: flow, recipe: flow_kinetix_mjc_half_cheetah, bases: {0: mjc_half_cheetah_mixer},
                     runs: mjc_half_cheetah, noise: 0.1, task: kinetix_mjc_half_cheetah, variant: mixer_scale, chunk: 8,
                     overrides: *finetune}
finetunes:
  paper: [remac.preset=paper]
  official: [remac.preset=official]
  ttrtc: [remac.method=ttrtc, remac.preset=paper]
row_sets:
  rtc_sweep:  # RTC's methods on the base and the three finetunes, d = 0..4, every valid h
    - {method: naive, harness: naive, delays: [0, 1, 2, 3, 4]}
    - {method: bid, harness: bid, delays: [0, 1, 2, 3, 4]}
    - {method: rtc, harness: rtc, delays: [0, 1, 2, 3, 4]}
    - {method: remac_paper, harness: remac, finetune: paper, delays: [0, 1, 2, 3, 4]}
    - {method: remac_official, harness: remac, finetune: official, delays: [0, 1, 2, 3, 4]}
    - {method: ttrtc, harness: ttrtc, finetune: ttrtc, delays: [0, 1, 2, 3, 4]}
stages:
  h17_unicycle:
    note: "h17_unicycle at the released scale: RTC's sweep (d = 0..4, every h), 256 rollouts, test seeds"
    setup: h17_unicycle
    seeds: [0]
    eval_seed: test
    results: own
    rows: [rtc_sweep]
  mjc_swimmer:
    note: "mjc_swimmer at the released scale: RTC's sweep (d = 0..4, every h), 256 rollouts, test seeds"
    setup: mjc_swimmer
    seeds: [0]
    eval_seed: test
    results: own
    rows: [rtc_sweep]
  mjc_half_cheetah:
    note: "mjc_half_cheetah at the released scale: RTC's sweep (d = 0..4, every h), 256 rollouts, test seeds"
    setup: mjc_half_cheetah
    seeds: [0]
    eval_seed: test
    results: own
    rows: [rtc_sweep]
