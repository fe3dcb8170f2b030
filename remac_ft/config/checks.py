"""The rules a merged configuration must satisfy, beyond the types OmegaConf checks.

``validate(cfg)`` runs after the loader has merged schema defaults, recipe, smoke and
overrides: the enum-like keys take one of their values (with a "did you mean"), counts are
positive, seeds lie in their range, the (delay d, execution horizon h) pairs fit the chunk
size P (SPEC section 1), the policy section is typed and checked by the policy's own config
class, and the method switches that need each other are set together. Every violation is a
ConfigError naming the key and the fix.
"""

from __future__ import annotations

import difflib
import math

from omegaconf import DictConfig, OmegaConf

from remac_ft.config.errors import ConfigError
from remac_ft.config.policy_section import (
    POLICY_META_KEYS,
    chunk_size,
    policy_config_class,
    policy_field_defaults,
    type_policy_section,
)
from remac_ft.config.presets import PRESETS
from remac_ft.envs.layouts import STATE_LAYOUTS
from remac_ft.kinetix.levels import is_kinetix_task
from remac_ft.tasks import ALOHA_TASKS, DATASET_TASK

TASKS = ALOHA_TASKS + (DATASET_TASK,)
DATASET_OBS = ("state", "pixels")
OBS_MODES = tuple(STATE_LAYOUTS)
# a copy of remac_ft.envs.aloha.CAMERAS (that module imports MuJoCo; the loader stays light)
CAMERAS = ("top", "angle", "front_close", "left_wrist", "right_wrist", "left_pillar", "right_pillar")
SIGMA_SCHEDULES = ("piecewise_linear", "linear", "cosine", "constant", "ramp_hold")  # = remac.schedules
PREFIX_INPUTS = ("clean", "noisy")
SELF_COND_ROWS = ("all", "prefix")
SAMPLING_INITS = ("prefix", "noise")
DELAY_MODELS = ("fixed", "noisy", "spiky", "window_max", "replay")
EVAL_METHODS = ("sync", "naive", "te", "bid", "rtc", "remac", "remac+rtc", "remac+bid", "remac+naive", "ttrtc",
                "a2c2", "remac+a2c2", "ttrtc+a2c2", "vlash")
VLASH_STATES = ("action", "delta")  # remac_ft.vlash.offsets
STATE_INPUTS = ("measured", "committed", "delta")  # remac.method=ttrtc remac.state_input
FINETUNE_METHODS = ("remac", "ttrtc", "a2c2", "vlash")  # a2c2: the correction head (remac_ft.a2c2)
A2C2_ON = ("base", "remac", "ttrtc")
AUTO_PRESET = "auto"  # remac.preset=auto: remac_ft.auto chooses among candidate finetunes
PREFIX_TIMES = ("chunk", "clean")
LR_SCHEDULES = ("cosine", "constant")
LOGGERS = ("csv", "wandb", "none")
DATA_FORMATS = ("auto", "hdf5", "lerobot")  # remac_ft.data.dataset.DATA_FORMATS
MAX_SEED = 20_000  # remac_ft.seeds: data and eval seeds live in [0, 20000)


def _check_auto(cfg: DictConfig) -> None:
    from remac_ft.auto.candidates import check_finetunes

    if cfg.remac.method != "remac":
        raise ConfigError(f"remac.preset=auto chooses the method itself; drop remac.method={cfg.remac.method}")
    try:
        check_finetunes(list(cfg.auto.finetunes), tuple(PRESETS))
    except ValueError as ex:
        raise ConfigError(str(ex)) from None
    if not 0.0 <= cfg.auto.tolerance <= 1.0:
        raise ConfigError(f"auto.tolerance must be in [0, 1], got {cfg.auto.tolerance}")
    if cfg.auto.validation_seed == cfg.auto.test_seed:
        raise ConfigError("auto.validation_seed and auto.test_seed must differ: nothing is reported on the "
                          "episodes it was chosen on")


def check_async_pair(d: int, h: int, P: int) -> None:
    """Raise ConfigError unless (delay d, execution horizon h) is valid for chunk size P:
    1 <= h, 0 <= d <= h, d < P, h + d <= P (SPEC section 1)."""
    d, h, P = int(d), int(h), int(P)
    if h < 1:
        raise ConfigError(f"h < 1: execution horizon h={h} must be at least 1")
    if d < 0:
        raise ConfigError(f"d < 0: delay d={d} must be non-negative")
    if d >= P:
        raise ConfigError(f"d >= P: delay d={d} is not shorter than the chunk size P={P}")
    if h + d > P:
        raise ConfigError(
            f"h + d > P: h={h} + d={d} = {h + d} exceeds the chunk size P={P}; the chunk "
            f"ends before the next one arrives (use h <= {P - d} or a larger policy.chunk_size)"
        )
    if d > h:
        raise ConfigError(f"d > h: delay d={d} exceeds the execution horizon h={h}; the next "
                          f"query would come before the previous chunk arrived")


def valid_horizons(d: int, P: int) -> list[int]:
    """Every h with (d, h) valid for chunk size P (what ``horizons=all`` means)."""
    return [h for h in range(1, P + 1) if _ok(d, h, P)]


def _ok(d, h, P) -> bool:
    try:
        check_async_pair(d, h, P)
        return True
    except ConfigError:
        return False


def _one_of(key: str, value, allowed) -> None:
    if value not in allowed:
        near = difflib.get_close_matches(str(value), list(allowed), n=1)
        hint = f" (did you mean {near[0]}?)" if near else ""
        raise ConfigError(f"{key} must be one of {', '.join(allowed)}; got '{value}'{hint}")


def _positive(key: str, value, zero_ok: bool = False) -> None:
    if value < 0 or (value == 0 and not zero_ok):
        raise ConfigError(f"{key} must be {'>= 0' if zero_ok else '> 0'}, got {value}")


def validate(cfg: DictConfig) -> None:
    """Semantic checks of a merged config; ConfigError with the key and the rule."""
    if is_kinetix_task(cfg.task.name):
        _check_kinetix(cfg)
    elif cfg.task.name == DATASET_TASK:
        _one_of("task.obs", cfg.task.obs, DATASET_OBS)
    else:
        _one_of("task.name", cfg.task.name, TASKS)
        _one_of("task.obs", cfg.task.obs, OBS_MODES)
        if cfg.task.obs == "symbolic":
            raise ConfigError(f"task.obs=symbolic is for Kinetix tasks (kinetix_<level>), not {cfg.task.name}; "
                              f"use state, state_noqvel or pixels")
    if cfg.task.obs == "pixels" and not cfg.task.cameras and cfg.task.name != DATASET_TASK:
        raise ConfigError("task.cameras is empty; pixel observations need at least one camera")
    for cam in cfg.task.cameras if cfg.task.name != DATASET_TASK else ():  # a dataset's are its own
        _one_of("task.cameras", cam, CAMERAS)
    if len(cfg.task.image_size) != 2 or min(cfg.task.image_size) < 1:
        raise ConfigError(f"task.image_size expects [H, W] (or HxW), got {list(cfg.task.image_size)}")
    _positive("task.episode_len", cfg.task.episode_len)
    _positive("data.episodes", cfg.data.episodes)
    _positive("data.workers", cfg.data.workers, zero_ok=True)
    if not 0.0 <= cfg.data.val_fraction < 1.0:
        raise ConfigError(f"data.val_fraction must be in [0, 1), got {cfg.data.val_fraction}")
    _one_of("data.format", cfg.data.format, DATA_FORMATS)
    if cfg.data.fps is not None:
        _positive("data.fps", cfg.data.fps)
    for key in ("data.seed", "eval.seed"):
        v = OmegaConf.select(cfg, key)
        if not 0 <= v < MAX_SEED:
            raise ConfigError(f"{key} must be in [0, {MAX_SEED}), got {v}")
    for sec in ("pretrain", "remac.train"):
        tc = OmegaConf.select(cfg, sec)
        _positive(f"{sec}.max_steps", tc.max_steps)
        _positive(f"{sec}.batch_size", tc.batch_size)
        _positive(f"{sec}.val_every", tc.val_every)
        _one_of(f"{sec}.optim.schedule", tc.optim.schedule, LR_SCHEDULES)
    _one_of("logger", cfg.logger, LOGGERS)
    _check_variants(cfg)

    r = cfg.remac
    _positive("remac.lora_rank", r.lora_rank)
    _one_of("remac.method", r.method, FINETUNE_METHODS)
    _one_of("remac.preset", r.preset, (*PRESETS, AUTO_PRESET))
    if r.preset == AUTO_PRESET:
        _check_auto(cfg)
    _one_of("a2c2.on", cfg.a2c2.on, A2C2_ON)
    if r.a2c2 and r.method not in ("remac", "ttrtc"):
        raise ConfigError(f"remac.a2c2=true trains the A2C2 head after a remac or ttrtc finetune; with "
                          f"remac.method={r.method} drop it (remac.method=a2c2 a2c2.on=... trains a head alone)")
    _one_of("remac.vlash_state", r.vlash_state, VLASH_STATES)
    _one_of("remac.state_input", r.state_input, STATE_INPUTS)
    if r.state_input != "measured" and r.method != "ttrtc":
        raise ConfigError(f"remac.state_input={r.state_input} is training-time RTC's future-state input (the "
                          f"prefix it holds is the committed actions); with remac.method={r.method} drop it "
                          f"or use remac.method=ttrtc (VLASH's own offsets: remac.method=vlash)")
    if r.state_input != "measured" and (is_kinetix_task(cfg.task.name) or cfg.task.obs == "symbolic"):
        raise ConfigError(
            f"remac.state_input={r.state_input} needs actions that are absolute joint targets in the state's "
            "units (ALOHA's qpos); a Kinetix action is a motor command: use remac.state_input=measured")
    if r.method == "vlash" and (is_kinetix_task(cfg.task.name) or cfg.task.obs == "symbolic"):
        raise ConfigError(
            "remac.method=vlash needs actions that are absolute joint targets in the state's units (ALOHA's "
            "qpos); a Kinetix action is a motor command, so the future state needs a simulator roll-forward "
            "(privileged information), which is not built: use it on an ALOHA task")
    _positive("a2c2.epochs", cfg.a2c2.epochs)
    if not (float(cfg.a2c2.state_noise) >= 0 and math.isfinite(float(cfg.a2c2.state_noise))):
        raise ConfigError(f"a2c2.state_noise is the std of the training noise on the head's state input "
                          f"(normalized units): a finite number >= 0 (0: none); got {cfg.a2c2.state_noise}")
    _positive("a2c2.train.batch_size", cfg.a2c2.train.batch_size)
    _positive("a2c2.train.val_every", cfg.a2c2.train.val_every)
    if cfg.a2c2.train.max_steps < 0 or not cfg.a2c2.hidden or min(cfg.a2c2.hidden) < 1:
        raise ConfigError("a2c2.train.max_steps must be >= 0 (0: a2c2.epochs decides) and a2c2.hidden a "
                          f"non-empty list of positive widths; got {cfg.a2c2.train.max_steps}, {list(cfg.a2c2.hidden)}")
    _one_of("remac.prefix_time", r.prefix_time, PREFIX_TIMES)
    if r.method == "ttrtc" or r.prefix_time == "clean":
        fields = policy_field_defaults(cfg.policy.get("type"))
        if fields is not None and "prefix_time" not in fields:
            what = "remac.method=ttrtc" if r.method == "ttrtc" else "remac.prefix_time=clean"
            raise ConfigError(
                f"{what} needs per-token time conditioning, which the {cfg.policy.type} policy does not "
                f"have (flow and diffusion do); use remac.method=remac with remac.prefix_time=chunk"
            )
    _one_of("remac.sigma_schedule", r.sigma_schedule, SIGMA_SCHEDULES)
    _one_of("remac.prefix_input", r.prefix_input, PREFIX_INPUTS)
    _one_of("remac.self_cond_rows", r.self_cond_rows, SELF_COND_ROWS)
    if r.self_cond_rows == "prefix" and r.curriculum and not r.prefix_mask:
        raise ConfigError("remac.self_cond_rows=prefix needs remac.prefix_mask=true (without a "
                          "delay there is no prefix to self-condition); set remac.self_cond_rows=all")
    if not 0.0 <= r.sigma_warmup <= r.sigma_end <= 1.0:
        raise ConfigError(
            f"remac.sigma_warmup <= remac.sigma_end must both lie in [0, 1]; got {r.sigma_warmup}, {r.sigma_end}"
        )
    if not 0.0 <= r.sigma_value <= 1.0:
        raise ConfigError(f"remac.sigma_value must be in [0, 1], got {r.sigma_value}")
    if r.delay_dist != "uniform":
        from remac_ft.remac.delay_dist import check_delay_dist  # deferred: config is imported first

        try:
            check_delay_dist(str(r.delay_dist))
        except ValueError as ex:
            raise ConfigError(f"remac.delay_dist must be 'uniform' or a delay trace file: {ex}") from None
    _one_of("remac.adapter_gate", r.adapter_gate, ("none", "mask"))
    _one_of("remac.lora_init_b", r.lora_init_b, ("zero", "random"))
    if r.mask_proj and r.adapter_gate != "mask":
        raise ConfigError("remac.mask_proj=true feeds the delay mask into the gated adapter; it needs "
                          "remac.adapter_gate=mask")
    for key in ("keep_loss", "sigma_final", "sigma_hold", "lora_dropout"):
        if not 0.0 <= float(r[key]) <= (1.0 if key != "keep_loss" else float("inf")):
            raise ConfigError(f"remac.{key} must be >= 0{' and <= 1' if key != 'keep_loss' else ''}, got {r[key]}")
    if not 0.0 <= float(r.ema) < 1.0:
        raise ConfigError(f"remac.ema is an EMA decay in [0, 1) (0 = off; the released code: 0.999), got {r.ema}")
    if int(r.schedule_epochs) < 0:
        raise ConfigError(f"remac.schedule_epochs must be >= 0 (0 = per step), got {r.schedule_epochs}")
    if r.q_min < 0 or r.q_min > r.q_max:
        raise ConfigError(f"remac.q_min <= remac.q_max must hold with q_min >= 0; got q_min={r.q_min}, q_max={r.q_max}")

    _one_of("sampling.init", cfg.sampling.init, SAMPLING_INITS)
    _positive("sampling.num_steps", cfg.sampling.num_steps)

    e = cfg.eval
    _one_of("eval.delay_model", e.delay_model, DELAY_MODELS)
    if e.delay_model == "replay" and not getattr(e, "trace", None):
        raise ConfigError("eval.delay_model=replay needs trace=FILE: the results file of "
                          "`remac-ft robot ... out=FILE.json` whose measured delays are replayed")
    inflight = getattr(e, "replay_inflight", None)
    if inflight is not None and (e.delay_model != "replay" or int(inflight) < 1):
        raise ConfigError(f"eval.replay_inflight={inflight}: the queries in flight of a replayed trace, >= 1, with "
                          "eval.delay_model=replay (leave it unset to replay the trace's own)")
    within = getattr(e, "replay_within", None)
    if within is not None and (e.delay_model != "replay" or int(within) < 0):
        raise ConfigError(f"eval.replay_within={within}: the delay estimate up to which a replayed trace's queries "
                          "are pipelined (a finetune's q_max), >= 0, with eval.delay_model=replay")
    if e.delay_model == "replay":
        from remac_ft.execution.traces import TraceError, load_trace  # a leaf module (numpy, json)

        try:
            load_trace(e.trace)
        except TraceError as ex:
            raise ConfigError(str(ex)) from None
    for m in e.methods:
        _one_of("eval.methods", m, EVAL_METHODS)
    _positive("eval.episodes", e.episodes)
    _positive("eval.num_envs", e.num_envs)
    _positive("eval.window", e.window)
    floor = getattr(e, "min_delay", 0)
    if isinstance(floor, bool) or not isinstance(floor, int) or floor < 0:
        raise ConfigError(f"eval.min_delay is the smallest delay (ticks) a query with a prefix is told (0: the "
                          f"estimate as it is): an integer >= 0, got {floor!r}")
    if isinstance(e.vlash_from, bool) or not isinstance(e.vlash_from, int) or e.vlash_from < 0:
        raise ConfigError(f"eval.vlash_from is the smallest delay (ticks) the VLASH finetune answers; below it "
                          f"the base does (0: VLASH everywhere): an integer >= 0, got {e.vlash_from!r}")
    for d in e.delays:
        if d < 0:
            raise ConfigError(f"eval.delays must be >= 0, got {d}")

    # the policy section: its own config class checks it
    if "type" not in cfg.policy or not isinstance(cfg.policy.type, str):
        raise ConfigError("policy.type is missing (e.g. policy=act or policy: {type: act})")
    cc = policy_config_class(cfg.policy.type)
    if cc is not None:
        type_policy_section(cfg, cc)
        try:
            cc.from_dict({k: v for k, v in OmegaConf.to_container(cfg.policy, resolve=True).items()
                          if k not in POLICY_META_KEYS})
        except ConfigError:
            raise
        except (ValueError, TypeError) as ex:
            raise ConfigError(str(ex)) from None

    if r.prefix_conditioning:
        _check_prefix_conditioning(cfg.policy.type)
        if r.prefix_input == "noisy":  # the prefix input is fed rows < d of the clean chunk
            raise ConfigError("remac.prefix_conditioning=true feeds the clean prefix rows to the prefix input, "
                              "and remac.prefix_input=noisy (remac.preset=official's) withholds them, so the "
                              "prefix input would never train; set remac.prefix_input=clean with it")

    P = chunk_size(cfg)
    if P is not None:
        if P < 1:
            raise ConfigError(f"policy.chunk_size must be >= 1, got {P}")
        if r.q_max >= P:
            raise ConfigError(
                f"remac.q_max < policy.chunk_size must hold; got q_max={r.q_max}, chunk_size={P}"
            )
        if e.delay_model != "replay":  # replay: the delays are the trace's, beyond d <= min(h, P - h)
            check_eval_pairs(list(e.delays), e.horizons, P)


def _check_prefix_conditioning(policy_type: str) -> None:
    """remac.prefix_conditioning needs a policy that implements the prefix input (ACT)."""
    try:
        from remac_ft.policies import registry
        from remac_ft.policies.base import ChunkPolicy
        cls = registry.policy_class(policy_type)
    except (ImportError, ValueError):
        return
    if cls.enable_prefix_conditioning is ChunkPolicy.enable_prefix_conditioning:
        raise ConfigError(
            f"remac.prefix_conditioning=true is not supported by the {policy_type} policy (ACT implements "
            f"it; flow and diffusion already take the prefix in their input): set remac.prefix_conditioning=false"
        )


def _check_kinetix(cfg: DictConfig) -> None:
    """A Kinetix task: a level the installed kinetix-env ships, symbolic observations."""
    from remac_ft.kinetix.levels import LevelError, level_file, task_level

    try:
        level_file(task_level(cfg.task.name))
    except LevelError as e:
        raise ConfigError(f"task.name: {e}") from None
    if cfg.task.obs != "symbolic":
        raise ConfigError(f"task.obs must be symbolic for Kinetix task {cfg.task.name}, got {cfg.task.obs!r}")
    k = cfg.kinetix
    if not k.expert_seeds:
        raise ConfigError("kinetix.expert_seeds must list at least one expert seed")
    for key in ("expert_steps", "num_envs", "rollout_steps", "ckpt_every", "demo_envs"):
        _positive(f"kinetix.{key}", k[key])
    if not 0.0 <= k.min_solve_rate <= 1.0:
        raise ConfigError(f"kinetix.min_solve_rate must be in [0, 1], got {k.min_solve_rate}")
    if cfg.eval.displace_prob > 0:
        raise ConfigError("eval.displace_prob > 0 displaces an ALOHA object; Kinetix tasks have none (set it to 0)")


def _check_variants(cfg: DictConfig) -> None:
    """The delay-sensitive variants' keys (remac_ft.variants): noise levels and strategies."""
    from remac_ft.variants.catalog import check_strategies

    for key in ("data.noise", "data.action_noise_std", "eval.action_noise_std"):
        v = OmegaConf.select(cfg, key)
        if v < 0:
            raise ConfigError(f"{key} is a standard deviation and must be >= 0, got {v} (0 turns the noise off)")
    try:
        check_strategies(cfg.task.name, list(cfg.data.strategies))
    except ValueError as e:
        raise ConfigError(f"data.strategies: {e}") from None


def check_eval_pairs(delays: list[int], horizons, P: int) -> None:
    """Every requested (d, h): with ``horizons="all"`` each d needs at least one valid h
    (a d >= P is an error); with explicit horizons every pair must be valid."""
    if horizons == "all":
        for d in delays:
            if d >= P:
                check_async_pair(d, max(d, 1), P)  # raises "d >= P"
            if not valid_horizons(d, P):
                raise ConfigError(
                    f"h + d > P: no execution horizon h is valid for delay d={d} with chunk size P={P} "
                    f"(needs d <= h <= P - d)"
                )
        return
    bad = []
    for d in delays:
        for h in horizons:
            try:
                check_async_pair(d, h, P)
            except ConfigError as ex:
                bad.append((d, h, str(ex)))
    if bad:
        hint = "; horizons=all runs every valid h of each d instead"
        if len(bad) == 1:
            raise ConfigError(f"eval (d={bad[0][0]}, h={bad[0][1]}): {bad[0][2]}{hint}")
        lines = "; ".join(f"(d={d}, h={h}) {msg.split(':')[0]}" for d, h, msg in bad)
        raise ConfigError(f"{bad[0][2]}\ninvalid (d, h) pairs for P={P}: {lines}{hint}")
