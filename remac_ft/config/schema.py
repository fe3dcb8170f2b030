"""The recipe schema: every key a recipe or a ``key=value`` override may set.

Recipes (``recipes/NAME.yaml``) are merged onto these defaults with OmegaConf in struct
mode, so an unknown key or a value of the wrong type is an error at load time, before
anything runs. The policy section is free-form here (each policy class has its own
config dataclass) and is checked by that class's ``PolicyConfig.from_dict``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, List, Optional


@dataclass
class TaskConfig:
    # transfer_cube | insertion | transfer_cube_moving (remac_ft.variants) | kinetix_<level>
    # | dataset (any LeRobot v3 / HDF5 dataset, no simulator: remac_ft.tasks)
    name: str = "transfer_cube"
    # state | state_noqvel | qpos | pixels | symbolic (Kinetix) (remac_ft.envs.layouts.STATE_LAYOUTS);
    # task.name=dataset: state | pixels
    obs: str = "state"
    cameras: List[str] = field(default_factory=lambda: ["top"])
    image_size: List[int] = field(default_factory=lambda: [120, 160])
    episode_len: int = 400


@dataclass
class DataKeysConfig:
    """Which dataset features a policy reads (task.name=dataset; ALOHA tasks: one each for
    state = qpos and action). Empty: the format's defaults (remac_ft.tasks.generic)."""

    state: List[str] = field(default_factory=list)  # concatenated in order
    action: List[str] = field(default_factory=list)
    images: List[str] = field(default_factory=list)  # video features (task.obs=pixels)


@dataclass
class DataConfig:
    dir: Optional[str] = None  # default: data/<task>_<obs>
    episodes: int = 50
    seed: int = 0  # data-generation seed (remac_ft.seeds.data_seed)
    noise: float = 0.0  # scripted demonstrator xyz jitter (ACT's inject_noise uses 0.01)
    # multimodal demonstrations: the strategy mixture, one drawn per episode from its seed
    # (remac_ft.variants.catalog.STRATEGIES; [] = the task's original single demonstrator)
    strategies: List[str] = field(default_factory=list)
    # Gaussian noise on every executed action of the recorded (joint-space) replay: radians
    # for the joints, normalized [0, 1] units for the grippers (as eval.action_noise_std)
    action_noise_std: float = 0.0
    workers: int = 2
    val_fraction: float = 0.1
    split_seed: int = 0
    # auto: a LeRobotDataset v3 root (meta/info.json) or HDF5 episode files; `data export`: the target
    format: str = "auto"  # auto | hdf5 | lerobot
    fps: Optional[int] = None  # `data export`: frames per second (default: the episodes' 1/dt)
    keys: DataKeysConfig = field(default_factory=DataKeysConfig)


@dataclass
class OptimConfig:
    lr: float = 1e-4
    weight_decay: float = 1e-4
    warmup_steps: int = 500
    schedule: str = "cosine"  # cosine | constant
    grad_clip: float = 1.0


@dataclass
class TrainConfig:
    max_steps: int = 20000
    batch_size: int = 64
    num_workers: int = 0
    val_every: int = 1000  # validation and checkpoint interval (steps)
    ema: bool = False
    ema_decay: float = 0.999
    optim: OptimConfig = field(default_factory=OptimConfig)


@dataclass
class TrainerConfig:
    """Passed through to ``lightning.Trainer`` (multi-process / multi-node use the same recipe)."""

    accelerator: str = "cpu"
    devices: Any = 1
    strategy: str = "auto"
    num_nodes: int = 1
    precision: str = "32-true"
    log_every_n_steps: int = 50


@dataclass
class RemacConfig:
    # which finetune: "remac" (the paper's method, shaped by the switches below) or "ttrtc"
    # (training-time RTC, SPEC section 9: d ~ U{q_min..q_max}, clean prefix rows at the clean
    # time, loss on rows >= d; ignores the curriculum, delta and annealing switches; writes
    # RUN/ttrtc, evaluated as the `ttrtc` method)
    method: str = "remac"
    # a named set of the keys below and sampling.init (remac_ft.config.presets): "paper"
    # = the defaults, exactly the paper's method; "best" = our provisional recipe. The
    # preset fills only the keys the recipe and the command line leave unset.
    preset: str = "paper"
    # LoRA
    lora_rank: int = 4
    lora_alpha: float = 8.0
    lora_dropout: float = 0.0
    target_modules: Optional[List[str]] = None  # default: the policy's default_lora_targets()
    # method components (all on = full REMAC; all off = the paper's "+LoRA" baseline)
    prefix_mask: bool = True
    curriculum: bool = True
    delta_loss: bool = True
    lambda_m: float = 0.01
    lambda_delta: float = 0.01
    # delay sampling: d ~ U{q..q_max}, q annealed linearly from q_max to q_min
    q_min: int = 0
    q_max: int = 4
    anneal_delays: bool = True  # false: d ~ U{q_min..q_max} from the start (not the paper's)
    # "uniform" (the above), or a `remac-ft robot out=` file: d drawn from the delays it measured,
    # clipped into [q, q_max] (remac_ft/remac/delay_dist.py)
    delay_dist: str = "uniform"
    # remac.method=vlash, the state input of a chunk planned d ahead: "action" (VLASH's: the
    # joint position := the last committed action) or "delta" (remac-ft's: the measured joint
    # position moved by the committed displacement, qpos_t + a_{t+d-1} - a_t; remac_ft/vlash)
    vlash_state: str = "action"
    # remac.method=ttrtc, the state input of a query with d committed actions: "measured" (the
    # observation's), "committed" (VLASH's input: the joint position := the prefix's last row,
    # for d > 0) or "delta" (the measured position moved by the committed displacement)
    state_input: str = "measured"
    # sigma schedule of the self-conditioned curriculum
    sigma_schedule: str = "piecewise_linear"  # piecewise_linear | linear | cosine | constant
    sigma_warmup: float = 0.2  # piecewise_linear: sigma = 1 until this fraction of training
    sigma_end: float = 0.8  # piecewise_linear: sigma reaches 0 at this fraction
    sigma_value: float = 1.0  # constant: the fixed sigma
    # which rows of a gamma = 0 sample take A~: "all" (SPEC eq. 4, the paper's) or "prefix"
    # (only rows < d, the model's prefix input; rows >= d keep the ground truth). Not the
    # paper's: with diffusion's eps target, "all" trains those samples to reproduce A~.
    self_cond_rows: str = "all"
    prefix_input: str = "clean"  # clean | noisy
    mask_embedding: bool = False
    # the time the clean prefix rows carry, in training and in prefix-held sampling: "chunk"
    # (the chunk's time, the paper's) or "clean" (per-token time, flow tau = 1: flow and
    # diffusion only; not the paper's)
    prefix_time: str = "chunk"
    # ACT only: a zero-initialised prefix input for the decoder (rows < d of A_mix in training,
    # the held prefix at sampling), trained as modules_to_save (remac_ft/policies/act/prefix.py)
    prefix_conditioning: bool = False
    cache_self_cond: bool = True  # keep one base sample A~ per training example (the base is frozen)
    # after a remac or ttrtc finetune, also train the A2C2 head on its chunks (RUN/a2c2/<method>;
    # evaluated as remac+a2c2 / ttrtc+a2c2); the head's own keys are the a2c2 section
    a2c2: bool = False
    # --- the authors' released code (SPEC section 11; remac.preset=official sets them all) ---
    # "mask": the delay-gated adapter y = W x + m_i s B(drop(A(x + mask_proj(m_i)))) on the
    # policy's per-row layers (remac_ft/remac/gate.py; lora_dropout then acts after A); "none"
    adapter_gate: str = "none"
    mask_proj: bool = False  # with adapter_gate=mask: the trained Linear(1, in_features) of m_i
    lora_init_b: str = "zero"  # zero (peft's default: the adapter starts as the identity) | random
    keep_loss: float = 0.0  # weight of mean((u_hat - u~)^2 (1 - m)): the prefix rows anchored to the base
    charbonnier: bool = False  # the masked term as sqrt(r^2 + 1e-6) per element instead of r^2 / |r|
    ema: float = 0.0  # EMA decay of the trained weights (0 = off); the EMA weights are saved and evaluated
    # > 0: progress counted in E "epochs" (progress = floor(E p) / E; q = floor(...)), as the
    # released code anneals d and sigma per epoch; 0 = per step
    schedule_epochs: int = 0
    sigma_final: float = 0.0  # ramp_hold: sigma at the end
    sigma_hold: float = 0.0  # ramp_hold: fraction held at sigma_value after the ramp (sigma_warmup)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(max_steps=3000, val_every=500))


@dataclass
class A2C2Config:
    """The A2C2 correction head (remac_ft.a2c2; ``remac.method=a2c2`` trains it)."""

    on: str = "base"  # the policy whose chunks it corrects: base (a2c2) | remac (remac+a2c2) | ttrtc (ttrtc+a2c2)
    hidden: List[int] = field(default_factory=lambda: [256, 512])
    epochs: int = 16  # the paper's; a2c2.train.max_steps > 0 overrides it
    # std (normalized units) of Gaussian noise on the head's state input in training steps only;
    # 0 = the paper's. Bounds the head's state feedback (docs/design.md "Peers under delay")
    state_noise: float = 0.0
    train: TrainConfig = field(default_factory=lambda: TrainConfig(
        max_steps=0, batch_size=512, val_every=200,
        optim=OptimConfig(lr=1e-4, weight_decay=1e-3, warmup_steps=500, grad_clip=5.0)))


@dataclass
class AutoConfig:
    """``remac.preset=auto`` (remac_ft.auto): which candidates `fit` trains and how it chooses."""

    # the candidate finetunes (remac_ft.auto.candidates.FINETUNES), cheapest first; each also with the A2C2 head
    finetunes: List[str] = field(default_factory=lambda: ["base", "lora", "ttrtc", "paper", "best", "official",
                                                          "vlash_gated"])
    heads: bool = True  # also every finetune with its A2C2 head
    tolerance: float = 0.02  # never more than this below naive at any d
    validation_seed: int = 1  # eval.seed of the episodes it chooses on (remac_ft.seeds.VALIDATION_EVAL_SEED)
    test_seed: int = 2  # eval.seed of the episodes it reports (remac_ft.seeds.TEST_EVAL_SEED)


@dataclass
class SamplingConfig:
    num_steps: int = 10  # flow integration / DDIM steps
    init: str = "prefix"  # prefix | noise (start of prefix-preserved sampling)


@dataclass
class EvalConfig:
    episodes: int = 50
    seed: int = 0  # evaluation seed (remac_ft.seeds.eval_seeds; disjoint from data seeds)
    methods: List[str] = field(default_factory=lambda: ["sync", "naive"])
    delays: List[int] = field(default_factory=lambda: [0])
    horizons: Any = "all"  # "all" or a list of h
    delay_model: str = "fixed"  # fixed | noisy | spiky | window_max | replay
    trace: Optional[str] = None  # replay: a `remac-ft robot out=` file whose measured delays are replayed
    # replay: queries in flight instead of the trace's (its delays under another schedule; what-if)
    replay_inflight: Optional[int] = None
    # replay: pipelined only while the delay estimate is <= this (a finetune's q_max; what-if)
    replay_within: Optional[int] = None
    window: int = 5  # window_max: how many measured delays the estimate looks back on
    num_envs: int = 16  # episodes stepped in lockstep
    workers: int = 2  # env worker processes
    action_noise_std: float = 0.0  # perturbation: Gaussian noise on executed actions
    displace_prob: float = 0.0  # perturbation: chance per episode of one object displacement
    displace_max: float = 0.05  # metres
    stop_on_success: bool = False  # end an episode at its first reward-4 step (default: full episode_len)
    torch_threads: int = 1  # torch intra-op threads for the policy during eval (0 = leave torch's setting)
    te_m: float = 0.01  # temporal ensembling weight exp(-m i)
    bid_samples: int = 16
    bid_rho: float = 0.9  # backward-cost decay
    rtc_beta: float = 5.0
    # method vlash: queries with a delay below this are answered by the base's naive chunk
    # (VLASH's input fails at small d; 0: VLASH everywhere, as published)
    vlash_from: int = 0
    # a query with a prefix is told at least this delay, at most the P - h rows it holds (the chunk
    # still spliced at the measured one); the official preset: >= P - 1, the whole overlap held
    min_delay: int = 0
    video: bool = False
    after_fit: bool = True  # `remac-ft fit` evaluates naive vs the finetune when it is done (false: skip)
    offline_samples: int = 4  # `remac-ft score`: samples per query for the spread over sampling noise


@dataclass
class KinetixConfig:
    """Kinetix tasks only (task.name=kinetix_<level>): the experts the demonstrations come from."""

    experts_dir: Optional[str] = None  # default: runs/kinetix_experts[_smoke]/<level>
    expert_seeds: List[int] = field(default_factory=lambda: [0, 1])
    expert_steps: int = 5_000_000  # PPO env steps per expert seed (trained when missing)
    num_envs: int = 64  # PPO environments
    rollout_steps: int = 64  # PPO rollout length per update
    ckpt_every: int = 5  # PPO updates between expert checkpoints
    min_solve_rate: float = 0.65  # a checkpoint qualifies for the demonstration mixture (RTC: 0.65)
    noise_std: float = 0.1  # Gaussian noise on executed actions while recording (RTC: 0.1)
    demo_envs: int = 32  # episodes recorded in lockstep


@dataclass
class RecipeConfig:
    name: str = "custom"
    task: TaskConfig = field(default_factory=TaskConfig)
    data: DataConfig = field(default_factory=DataConfig)
    policy: Any = field(default_factory=lambda: {"type": "act"})
    pretrain: TrainConfig = field(default_factory=TrainConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    remac: RemacConfig = field(default_factory=RemacConfig)
    a2c2: A2C2Config = field(default_factory=A2C2Config)
    auto: AutoConfig = field(default_factory=AutoConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    kinetix: KinetixConfig = field(default_factory=KinetixConfig)
    # common command keys
    run_dir: Optional[str] = None  # default: runs/<recipe name>
    ckpt: Optional[str] = None  # a run directory or checkpoint to read
    out: Optional[str] = None  # output path for `data generate` and `merge`
    seed: int = 0  # training seed
    smoke: bool = False  # shrink everything so the whole pipeline runs in minutes on 2 CPUs
    resume: bool = False
    logger: str = "csv"  # csv | wandb | none (wandb runs offline unless WANDB_MODE says otherwise)
    device: str = "cpu"
