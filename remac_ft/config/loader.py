"""Load a recipe and ``key=value`` overrides into one checked configuration.

``load_config(["recipe=act_transfer_cube", "trainer.max_steps=100"], command="pretrain")``

Merge order (later wins)::

    schema defaults (remac_ft.config.schema.RecipeConfig, struct mode)
      <- recipe YAML (recipes/NAME.yaml, or recipe=path/to/file.yaml)
      <- smoke shrinking (only when smoke=true, from the recipe or the command line)
      <- command-line overrides, in the order given
      <- remac.preset: its keys that neither the recipe nor the command line set
         (remac_ft.config.presets; "paper" = the defaults)
      -> derived defaults (data.dir, run_dir) -> checks

Recipes are searched in ``$REMAC_FT_RECIPES`` (one or more directories separated by
``os.pathsep``), then ``./recipes``, then the ``recipes/`` folder of the repository this
package lives in (editable installs). ``eval`` and ``merge`` with ``ckpt=RUN`` and no
``recipe=`` start from the resolved recipe the run saved (``recipe.yaml`` in RUN,
RUN/remac, RUN/base or RUN/merged), if there is one.

Override values
---------------
``a.b.c=VALUE`` sets any schema key; the value is converted to the key's type and a
wrong type is an error that names the key and the type. List keys take a comma list
(``eval.methods=naive,te``, ``eval.delays=0,1,2``) or YAML list syntax (``[0,1,2]``).
``null``/``none`` sets an optional key to None. ``task.image_size`` also takes ``HxW``
(``120x160``). ``eval.horizons`` is ``all`` or a list of h. ``policy.KEY=VALUE`` sets any
key of the policy section; the section is checked by the policy class's own config
(``PolicyConfig.from_dict``) after merging.
``policy.module=mypkg.policy`` (or a path to a ``.py`` file) is imported first, so that a
policy it registers can be named by ``policy.type``; installed packages can instead declare
their policies under the entry-point group ``remac_ft.policies``.

Aliases (top-level shortcuts)
-----------------------------
=============== ============================ ===========================================
alias           key                          commands
=============== ============================ ===========================================
task=NAME       task.name                    all
obs=MODE        task.obs                     all
cameras=A,B     task.cameras                 all
image_size=HxW  task.image_size              all
policy=TYPE     policy.type                  all (*)
methods=A,B     eval.methods                 all
delays=0,2,4    eval.delays                  all
horizons=all|12 eval.horizons                all
delay_model=M   eval.delay_model             all
episodes=N      data.episodes                data generate
episodes=N      eval.episodes                eval
seed=N          data.seed                    data generate (elsewhere: the training seed)
seed=N          eval.seed                    eval
workers=N       data.workers                 data generate
workers=N       eval.workers                 eval
noise=X         data.noise                   data generate
strategies=A,B  data.strategies              data generate
path=DIR        data.dir                     data info, data export
format=F        data.format                  data info, data export
fps=N           data.fps                     data export
=============== ============================ ===========================================

(*) when ``policy=TYPE`` changes the type, the recipe's policy keys that the new type's
config does not know are dropped (``chunk_size`` is kept).

``episodes=`` outside ``data generate`` and ``eval`` is ambiguous and an error.

Smoke mode
----------
``smoke=true`` shrinks any recipe so its whole pipeline runs in a few minutes on 2 CPU
cores (see ``SMOKE``), and moves the outputs to ``data/<task>_<obs>_smoke`` and
``runs/<name>_smoke``. It is applied before the command-line overrides, so explicit
overrides win, but after a command-line ``policy=TYPE``, so it shrinks the switched-to policy. ``task.episode_len`` is *not* shrunk: the scripted demonstrators hand the
cube over at step ~310 of 400, so shorter episodes produce no successful demonstrations.
"""

from __future__ import annotations

import dataclasses
import difflib
import os
import re
import typing
from pathlib import Path
from typing import Any

import yaml
from omegaconf import DictConfig, OmegaConf

from remac_ft.config.presets import PRESETS, preset_keys
from remac_ft.config.schema import RecipeConfig
from remac_ft.envs.layouts import STATE_LAYOUTS, data_obs
from remac_ft.kinetix.levels import is_kinetix_task


class ConfigError(ValueError):
    """A recipe or override that cannot be used; the message says which key and why."""


# ----------------------------------------------------------------------------- constants

TASKS = ("transfer_cube", "insertion", "transfer_cube_moving")
OBS_MODES = tuple(STATE_LAYOUTS)
# a copy of remac_ft.envs.aloha.CAMERAS (that module imports MuJoCo; the loader stays light)
CAMERAS = ("top", "angle", "front_close", "left_wrist", "right_wrist", "left_pillar", "right_pillar")
SIGMA_SCHEDULES = ("piecewise_linear", "linear", "cosine", "constant")
PREFIX_INPUTS = ("clean", "noisy")
SELF_COND_ROWS = ("all", "prefix")
SAMPLING_INITS = ("prefix", "noise")
DELAY_MODELS = ("fixed", "noisy", "spiky", "window_max")
EVAL_METHODS = ("sync", "naive", "te", "bid", "rtc", "remac", "remac+rtc", "remac+bid", "remac+naive", "ttrtc")
FINETUNE_METHODS = ("remac", "ttrtc")
PREFIX_TIMES = ("chunk", "clean")
LR_SCHEDULES = ("cosine", "constant")
LOGGERS = ("csv", "wandb", "none")
DATA_FORMATS = ("auto", "hdf5", "lerobot")  # remac_ft.data.dataset.DATA_FORMATS
MAX_SEED = 20_000  # remac_ft.seeds: data and eval seeds live in [0, 20000)

#: the file a run directory keeps its resolved recipe in (``save_resolved``)
RESOLVED_NAME = "recipe.yaml"

COMMON_ALIASES = {
    "task": "task.name",
    "obs": "task.obs",
    "cameras": "task.cameras",
    "image_size": "task.image_size",
    "policy": "policy.type",
    "methods": "eval.methods",
    "delays": "eval.delays",
    "horizons": "eval.horizons",
    "delay_model": "eval.delay_model",
}
COMMAND_ALIASES = {
    "data generate": {"episodes": "data.episodes", "seed": "data.seed", "workers": "data.workers",
                      "noise": "data.noise", "strategies": "data.strategies"},
    "eval": {"episodes": "eval.episodes", "seed": "eval.seed", "workers": "eval.workers"},
    "data info": {"path": "data.dir", "format": "data.format"},
    "data export": {"path": "data.dir", "format": "data.format", "fps": "data.fps"},
}
_AMBIGUOUS = {"episodes": ("data.episodes", "eval.episodes")}

#: what smoke=true sets (before the command-line overrides)
SMOKE = {
    "data.episodes": 2,
    "pretrain.max_steps": 30,
    "pretrain.val_every": 15,
    "pretrain.batch_size": 16,
    "pretrain.optim.warmup_steps": 3,
    "remac.train.max_steps": 20,
    "remac.train.val_every": 10,
    "remac.train.batch_size": 16,
    "remac.train.optim.warmup_steps": 2,
    "trainer.log_every_n_steps": 5,
    "eval.episodes": 2,
    "eval.num_envs": 2,
    "eval.workers": 0,
    "eval.bid_samples": 4,
    # Kinetix tasks: two tiny experts (a few PPO updates), every checkpoint admitted
    "kinetix.expert_steps": 64,
    "kinetix.num_envs": 2,
    "kinetix.rollout_steps": 16,
    "kinetix.ckpt_every": 1,
    "kinetix.min_solve_rate": 0.0,
    "kinetix.demo_envs": 2,
}
# policy config fields shrunk by smoke (only ints, only downwards)
_SMOKE_POLICY_DIM = re.compile(r"^(dim|hidden_dim|d_model|model_dim|embed_dim|hidden_size|latent_dim|obs_dim_hidden)$")
_SMOKE_POLICY_FF = re.compile(r"(ff_dim|ffn_dim|mlp_dim|dim_feedforward|feedforward_dim)$")
_SMOKE_POLICY_LAYERS = re.compile(r"(^|_)layers$|^n_(enc|dec)$|^depth$")
_SMOKE_POLICY_HEADS = re.compile(r"(^|_)(n_?heads|num_heads|heads)$")


# ----------------------------------------------------------------------------- schema key table

def _schema_keys() -> dict[str, Any]:
    """Every dotted leaf key of the schema -> its type annotation."""
    out: dict[str, Any] = {}

    def walk(cls, prefix):
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            t = hints[f.name]
            key = prefix + f.name
            if dataclasses.is_dataclass(t):
                walk(t, key + ".")
            else:
                out[key] = t
    walk(RecipeConfig, "")
    return out


SCHEMA_KEYS = _schema_keys()
_POLICY_KEYS = ("policy.type", "policy.chunk_size", "policy.module")  # the policy keys every policy has
#: keys of the policy section that are not the policy config's fields: the type, and the
#: module that registers it (``policy.module=mypkg.policy``; see remac_ft.policies.registry)
POLICY_META_KEYS = ("type", "module")
_GROUPS = {k.rsplit(".", i)[0] for k in SCHEMA_KEYS for i in range(1, k.count(".") + 1)}


def _unwrap(t) -> tuple[Any, bool]:
    """(inner type, optional?) of an annotation."""
    if typing.get_origin(t) is typing.Union:
        args = [a for a in typing.get_args(t) if a is not type(None)]
        return args[0], True
    return t, False


def _type_name(t) -> str:
    inner, opt = _unwrap(t)
    if typing.get_origin(inner) in (list, typing.List):
        (el,) = typing.get_args(inner) or (Any,)
        s = f"a list of {getattr(el, '__name__', 'values')}"
    elif inner is Any:
        s = "any value"
    else:
        s = inner.__name__
    return s + " or null" if opt else s


def suggest(key: str, n: int = 3) -> list[str]:
    """The nearest valid keys (full dotted keys and aliases) for an unknown ``key``."""
    pool = sorted(SCHEMA_KEYS) + sorted(_GROUPS) + sorted(COMMON_ALIASES) + ["recipe"] + list(_POLICY_KEYS)
    scored = [(difflib.SequenceMatcher(None, key, k).ratio(), k) for k in pool]
    scored = sorted([s for s in scored if s[0] >= 0.6], reverse=True)
    full = [k for r, k in scored if r >= scored[0][0] - 0.08] if scored else []
    # match on the last component: max_step -> pretrain.max_steps, remac.train.max_steps
    last = key.rsplit(".", 1)[-1]
    tails: dict[str, list[str]] = {}
    for k in list(SCHEMA_KEYS) + list(_POLICY_KEYS):
        tails.setdefault(k.rsplit(".", 1)[-1], []).append(k)
    tail = [k for t in difflib.get_close_matches(last, list(tails), n=2, cutoff=0.75) for k in tails[t]]
    order = (full + tail) if "." in key else (tail + full)
    out: list[str] = []
    for k in order:
        if k not in out:
            out.append(k)
    return out[:n]


def _unknown_key(key: str, where: str = "") -> ConfigError:
    near = suggest(key)
    hint = f"; did you mean {', '.join(near)}?" if near else ""
    return ConfigError(f"unknown key '{key}'{where}{hint} (`remac-ft validate --help` lists the sections)")


# ----------------------------------------------------------------------------- value conversion

_NULLS = ("null", "none", "~")
_TRUE = ("true", "yes", "on", "1")
_FALSE = ("false", "no", "off", "0")


def _strip_quotes(s: str) -> str:
    s = s.strip()
    if len(s) >= 2 and s[0] == s[-1] and s[0] in "'\"":
        return s[1:-1]
    return s


def _bad(key, t, value) -> ConfigError:
    return ConfigError(f"{key} expects {_type_name(t)}, got {value!r}")


def _scalar(key: str, t, el, value, from_str: bool):
    """Convert one scalar ``value`` to type ``el`` (``t`` is the full annotation, for messages)."""
    if el is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.strip().lower() in _TRUE + _FALSE:
            return value.strip().lower() in _TRUE
        raise _bad(key, t, value)
    if el is int:
        if isinstance(value, bool):
            raise _bad(key, t, value)
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer() and not from_str:
            return int(value)
        if isinstance(value, str):
            try:
                return int(value.strip())
            except ValueError:
                pass
        raise _bad(key, t, value)
    if el is float:
        if isinstance(value, bool):
            raise _bad(key, t, value)
        if isinstance(value, (int, float)):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value.strip())
            except ValueError:
                pass
        raise _bad(key, t, value)
    if el is str:
        if isinstance(value, str):
            return _strip_quotes(value) if from_str else value
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return str(value)
        raise _bad(key, t, value)
    return value


def _split_list(s: str) -> list:
    s = s.strip()
    if s.startswith("["):
        try:
            v = yaml.safe_load(s)
        except yaml.YAMLError as e:
            raise ConfigError(f"cannot parse list {s!r}: {e}") from None
        return v if isinstance(v, list) else [v]
    if s == "":
        return []
    return [p.strip() for p in s.split(",")]


def _image_size(key: str, t, value, from_str: bool):
    if isinstance(value, str):
        m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", value)
        if m:
            return [int(m.group(1)), int(m.group(2))]
    return None


def convert(key: str, value, from_str: bool = True):
    """``value`` (a command-line string, or a YAML value when ``from_str`` is False)
    converted to the type of schema key ``key``; ConfigError names the key and type."""
    t = SCHEMA_KEYS[key]
    inner, optional = _unwrap(t)
    # "none"/"null" on the command line is null, except for a plain string key (logger=none)
    null_str = from_str and isinstance(value, str) and value.strip().lower() in _NULLS
    if value is None or (null_str and (optional or inner is not str)):
        if optional:
            return None
        raise ConfigError(f"{key} expects {_type_name(t)}, got null")
    if key == "task.image_size":
        hw = _image_size(key, t, value, from_str)
        if hw is not None:
            return hw
    if key == "eval.horizons":
        return _horizons(value, from_str)
    if inner is Any:
        if from_str and isinstance(value, str):
            try:
                return yaml.safe_load(value)
            except yaml.YAMLError:
                return value
        return value
    if typing.get_origin(inner) in (list, typing.List):
        (el,) = typing.get_args(inner) or (Any,)
        if isinstance(value, str):
            items = _split_list(value)
            item_from_str = True
        elif isinstance(value, (list, tuple)) or OmegaConf.is_list(value):
            items = list(value)
            item_from_str = False
        else:
            items = [value]
            item_from_str = False
        try:
            return [_scalar(key, t, el, v, item_from_str or isinstance(v, str)) for v in items]
        except ConfigError:
            raise _bad(key, t, value) from None
    return _scalar(key, t, inner, value, from_str)


def _horizons(value, from_str: bool):
    bad = ConfigError(f"eval.horizons expects 'all' or a list of int, got {value!r}")
    if isinstance(value, str):
        if value.strip().lower() == "all":
            return "all"
        items = _split_list(value)
    elif isinstance(value, bool):
        raise bad
    elif isinstance(value, int):
        items = [value]
    elif isinstance(value, (list, tuple)) or OmegaConf.is_list(value):
        items = list(value)
    else:
        raise bad
    out = []
    for v in items:
        try:
            out.append(_scalar("eval.horizons", int, int, v, isinstance(v, str)))
        except ConfigError:
            raise bad from None
    return out


def _policy_value(name: str, value, from_str: bool, field_default=None):
    if not from_str or not isinstance(value, str):
        return value
    if isinstance(field_default, (list, tuple)) and not value.strip().startswith("[") \
            and value.strip().lower() not in _NULLS:
        return [yaml.safe_load(p) for p in _split_list(value)]
    try:
        return yaml.safe_load(value)
    except yaml.YAMLError:
        return value


# ----------------------------------------------------------------------------- recipes

def recipe_dirs() -> list[Path]:
    """Where ``recipe=NAME`` is looked up, in order."""
    dirs = []
    env = os.environ.get("REMAC_FT_RECIPES")
    if env:
        dirs += [Path(p) for p in env.split(os.pathsep) if p]
    dirs.append(Path.cwd() / "recipes")
    dirs.append(Path(__file__).resolve().parents[2] / "recipes")
    seen, out = set(), []
    for d in dirs:
        r = d.resolve() if d.exists() else d
        if r not in seen:
            seen.add(r)
            out.append(d)
    return out


def available_recipes() -> dict[str, Path]:
    """Recipe name -> file, the first directory in ``recipe_dirs()`` winning."""
    found: dict[str, Path] = {}
    for d in recipe_dirs():
        if d.is_dir():
            for p in sorted(d.glob("*.yaml")):
                found.setdefault(p.stem, p)
    return dict(sorted(found.items()))


def recipe_description(path: str | Path) -> str:
    """The first comment line of a recipe file (its one-line description)."""
    for line in Path(path).read_text().splitlines():
        s = line.strip()
        if s.startswith("#"):
            return s.lstrip("#").strip()
        if s:
            break
    return ""


def find_recipe(name: str) -> Path:
    p = Path(name)
    if p.suffix in (".yaml", ".yml") or os.sep in name:
        if p.is_file():
            return p
        raise ConfigError(f"recipe file {name} does not exist")
    recipes = available_recipes()
    if name in recipes:
        return recipes[name]
    near = difflib.get_close_matches(name, list(recipes), n=1)
    hint = f"did you mean {near[0]}? " if near else ""
    listing = ", ".join(recipes) if recipes else "(none found)"
    raise ConfigError(
        f"unknown recipe '{name}'; {hint}available recipes: {listing} "
        f"(searched {', '.join(str(d) for d in recipe_dirs())})"
    )


def _read_yaml(path: Path) -> dict:
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({e})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a recipe must be a mapping of keys, got {type(data).__name__}")
    return data


def _flatten(d: dict, prefix: str = "") -> list[tuple[str, Any]]:
    """Recipe mapping -> (dotted key, value) pairs, stopping at schema leaves and inside policy."""
    out = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if key == "policy":
            if v is None:
                continue
            if not isinstance(v, dict):
                raise ConfigError(f"policy expects a mapping (e.g. {{type: act, chunk_size: 20}}), got {v!r}")
            out += [(f"policy.{pk}", pv) for pk, pv in v.items()]
        elif key in _GROUPS and isinstance(v, dict):
            out += _flatten(v, key + ".")
        else:
            out.append((key, v))
    return out


# ----------------------------------------------------------------------------- policy helpers

def _policy_config_class(policy_type: str):
    """The policy's config dataclass, or None while remac_ft.policies is not importable or
    registers nothing (the policies are optional for config loading)."""
    try:
        from remac_ft.policies import registry
        cls = registry.policy_class(policy_type)
    except ImportError:
        return None
    except registry.PolicyPluginError as e:
        raise ConfigError(str(e)) from None
    except ValueError as e:
        if not registry.POLICY_REGISTRY:
            return None
        raise ConfigError(f"policy.type: {e}") from None
    return cls.config_class


def _import_policy_module(recipe_data: dict | None, pairs: list[tuple[str, Any]]) -> str | None:
    """``policy.module=mypkg.policy`` (recipe or command line; the last one wins): import it
    before anything looks the policy type up, so the module's ``@register_policy`` runs.
    Returns the spec to save (``registry.import_policy_module``: independent of the cwd)."""
    section = (recipe_data or {}).get("policy")
    spec = section.get("module") if isinstance(section, dict) else None
    for key, value in pairs:
        if key == "policy.module":
            spec = value
    if spec is None or (isinstance(spec, str) and spec.strip().lower() in _NULLS):
        return None
    if not isinstance(spec, str):
        raise ConfigError(f"policy.module expects a module name or a .py path, got {spec!r}")
    from remac_ft.policies import registry

    try:
        return registry.import_policy_module(spec)
    except registry.PolicyPluginError as e:
        raise ConfigError(str(e)) from None


def _policy_field_defaults(policy_type) -> dict | None:
    cc = _policy_config_class(str(policy_type)) if policy_type else None
    if cc is None:
        return None
    out = {}
    for f in dataclasses.fields(cc):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            out[f.name] = f.default_factory()  # type: ignore[misc]
    return out


def chunk_size(cfg: DictConfig) -> int | None:
    """P of the configured policy: policy.chunk_size, else the policy config's default,
    else None when neither is known."""
    if "chunk_size" in cfg.policy:
        return int(cfg.policy.chunk_size)
    d = _policy_field_defaults(cfg.policy.get("type"))
    if d and "chunk_size" in d:
        return int(d["chunk_size"])
    return None


# ----------------------------------------------------------------------------- checks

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
    else:
        _one_of("task.name", cfg.task.name, TASKS)
        _one_of("task.obs", cfg.task.obs, OBS_MODES)
        if cfg.task.obs == "symbolic":
            raise ConfigError(f"task.obs=symbolic is for Kinetix tasks (kinetix_<level>), not {cfg.task.name}; "
                              f"use state, state_noqvel or pixels")
    if cfg.task.obs == "pixels" and not cfg.task.cameras:
        raise ConfigError("task.cameras is empty; pixel observations need at least one camera")
    for cam in cfg.task.cameras:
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
    _one_of("remac.preset", r.preset, tuple(PRESETS))
    _one_of("remac.prefix_time", r.prefix_time, PREFIX_TIMES)
    if r.method == "ttrtc" or r.prefix_time == "clean":
        fields = _policy_field_defaults(cfg.policy.get("type"))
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
    if r.q_min < 0 or r.q_min > r.q_max:
        raise ConfigError(f"remac.q_min <= remac.q_max must hold with q_min >= 0; got q_min={r.q_min}, q_max={r.q_max}")

    _one_of("sampling.init", cfg.sampling.init, SAMPLING_INITS)
    _positive("sampling.num_steps", cfg.sampling.num_steps)

    e = cfg.eval
    _one_of("eval.delay_model", e.delay_model, DELAY_MODELS)
    for m in e.methods:
        _one_of("eval.methods", m, EVAL_METHODS)
    _positive("eval.episodes", e.episodes)
    _positive("eval.num_envs", e.num_envs)
    _positive("eval.window", e.window)
    for d in e.delays:
        if d < 0:
            raise ConfigError(f"eval.delays must be >= 0, got {d}")

    # the policy section: its own config class checks it
    if "type" not in cfg.policy or not isinstance(cfg.policy.type, str):
        raise ConfigError("policy.type is missing (e.g. policy=act or policy: {type: act})")
    cc = _policy_config_class(cfg.policy.type)
    if cc is not None:
        _check_policy_types(cfg, cc)
        try:
            cc.from_dict({k: v for k, v in OmegaConf.to_container(cfg.policy, resolve=True).items()
                          if k not in POLICY_META_KEYS})
        except ConfigError:
            raise
        except (ValueError, TypeError) as ex:
            raise ConfigError(str(ex)) from None

    if r.prefix_conditioning:
        _check_prefix_conditioning(cfg.policy.type)

    P = chunk_size(cfg)
    if P is not None:
        if P < 1:
            raise ConfigError(f"policy.chunk_size must be >= 1, got {P}")
        if r.q_max >= P:
            raise ConfigError(
                f"remac.q_max < policy.chunk_size must hold; got q_max={r.q_max}, chunk_size={P}"
            )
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


def _check_policy_types(cfg: DictConfig, config_class) -> None:
    """Each policy key against the type of its field's default (ints widen to floats)."""
    defaults = _policy_field_defaults(cfg.policy.type) or {}
    for name, value in list(cfg.policy.items()):
        if name == "type" or name not in defaults or defaults[name] is None or value is None:
            continue
        d = defaults[name]
        if OmegaConf.is_config(value):
            value = OmegaConf.to_container(value, resolve=True)
        ok = True
        if isinstance(d, bool):
            ok = isinstance(value, bool)
            tname = "bool"
        elif isinstance(d, int):
            ok = isinstance(value, int) and not isinstance(value, bool)
            tname = "int"
        elif isinstance(d, float):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            tname = "float"
            if ok:
                cfg.policy[name] = float(value)
        elif isinstance(d, str):
            ok = isinstance(value, str)
            tname = "str"
        elif isinstance(d, (list, tuple)):
            ok = isinstance(value, (list, tuple))
            el = type(d[0]) if d else None
            if ok and el in (int, float):
                ok = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
            tname = f"a list of {el.__name__}" if el else "a list"
        else:
            continue
        if not ok:
            raise ConfigError(f"policy.{name} expects {tname}, got {value!r} ({config_class.__name__})")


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
        if len(bad) == 1:
            raise ConfigError(f"eval (d={bad[0][0]}, h={bad[0][1]}): {bad[0][2]}")
        lines = "; ".join(f"(d={d}, h={h}) {msg.split(':')[0]}" for d, h, msg in bad)
        raise ConfigError(f"{bad[0][2]}\ninvalid (d, h) pairs for P={P}: {lines}")


# ----------------------------------------------------------------------------- loading

def _parse_args(args: list[str], command: str | None) -> tuple[str | None, list[tuple[str, str]]]:
    aliases = {**COMMON_ALIASES, **COMMAND_ALIASES.get(command or "", {})}
    recipe = None
    pairs = []
    for tok in args:
        if "=" not in tok:
            raise ConfigError(f"expected key=value, got '{tok}'")
        key, value = tok.split("=", 1)
        key = key.strip()
        if key.startswith("--"):
            key = key[2:]
        if key == "recipe":
            recipe = value
            continue
        if key in aliases:
            key = aliases[key]
        elif key in _AMBIGUOUS:
            opts = _AMBIGUOUS[key]
            raise ConfigError(
                f"'{key}=' is ambiguous here (it means {opts[0]} for `data generate` and "
                f"{opts[1]} for `eval`); write {' or '.join(o + '=' for o in opts)}"
            )
        pairs.append((key, value))
    return recipe, pairs


def _check_key(key: str) -> None:
    if key in SCHEMA_KEYS or key.startswith("policy."):
        if key.startswith("policy.") and not key[len("policy."):]:
            raise _unknown_key(key)
        return
    if key in _GROUPS:
        raise ConfigError(f"'{key}' is a section, not a value; set its keys ({key}.KEY=VALUE)")
    raise _unknown_key(key)


def _set(cfg: DictConfig, key: str, value, from_str: bool, where: str = "") -> None:
    _check_key(key)
    if key.startswith("policy."):
        name = key[len("policy."):]
        default = None
        if from_str and isinstance(value, str):  # a comma list for a list field?
            default = (_policy_field_defaults(cfg.policy.get("type")) or {}).get(name)
        value = _policy_value(name, value, from_str, default)
        OmegaConf.update(cfg.policy, name, value, merge=False)
        return
    try:
        v = convert(key, value, from_str)
    except ConfigError as e:
        raise ConfigError(f"{e}{where}") from None
    try:
        OmegaConf.update(cfg, key, v, merge=False)
    except Exception as e:  # OmegaConf's own validation: should not happen after convert
        raise ConfigError(f"{key}: {e}{where}") from None


def _set_policy_type(cfg: DictConfig, new_type: str) -> None:
    new_type = _strip_quotes(str(new_type))
    old = dict(OmegaConf.to_container(cfg.policy, resolve=True))
    if old.get("type") == new_type:
        return
    keep = {"type": new_type}
    defaults = _policy_field_defaults(new_type)
    for k, v in old.items():
        if k == "type":
            continue
        if k in ("chunk_size", "module") or (defaults is not None and k in defaults):
            keep[k] = v
    cfg.policy = keep
    OmegaConf.set_struct(cfg.policy, False)


def _apply_smoke(cfg: DictConfig, recipe_set: set[str]) -> None:
    for key, value in SMOKE.items():
        OmegaConf.update(cfg, key, value, merge=False)
    for key in ("data.dir", "run_dir"):
        v = OmegaConf.select(cfg, key)
        if v is not None and key in recipe_set and not str(v).endswith("_smoke"):
            OmegaConf.update(cfg, key, f"{str(v).rstrip('/')}_smoke", merge=False)
    # policy sizes: only fields the policy config has (or the recipe sets), only downwards
    fields = dict(_policy_field_defaults(cfg.policy.get("type")) or {})
    fields.update({k: v for k, v in OmegaConf.to_container(cfg.policy, resolve=True).items() if k != "type"})
    shrunk_dim = False
    for name, cur in fields.items():
        if not isinstance(cur, int) or isinstance(cur, bool):
            continue
        if _SMOKE_POLICY_DIM.search(name):
            cfg.policy[name] = min(cur, 32)
            shrunk_dim = True
        elif _SMOKE_POLICY_FF.search(name):
            cfg.policy[name] = min(cur, 64)
        elif _SMOKE_POLICY_LAYERS.search(name):
            cfg.policy[name] = min(cur, 1)
    for name, cur in fields.items():  # conv widths of the image encoder
        if name.endswith("channels") and isinstance(cur, (list, tuple)) and cur and all(
                isinstance(c, int) and not isinstance(c, bool) for c in cur):
            cfg.policy[name] = [min(int(c), 16) for c in cur]
    if shrunk_dim:
        for name, cur in fields.items():
            if isinstance(cur, int) and not isinstance(cur, bool) and _SMOKE_POLICY_HEADS.search(name):
                h = min(cur, 4)
                while 32 % h:
                    h -= 1
                cfg.policy[name] = h


def _resolved_from_run(ckpt: str) -> Path | None:
    """The resolved recipe a run saved: RUN/recipe.yaml, RUN/remac/, RUN/base/, or next to a
    checkpoint directory."""
    p = Path(ckpt)
    cands = [p, p / "remac", p / "base", p / "merged", p.parent] if p.is_dir() else [p.parent]
    for d in cands:
        if (d / RESOLVED_NAME).is_file():
            return d / RESOLVED_NAME
    return None


def load_config(args: list[str] | tuple[str, ...] = (), command: str | None = None) -> DictConfig:
    """Merge schema defaults, a recipe, smoke shrinking and ``key=value`` overrides into a
    checked config (struct mode). ``command`` ("data generate", "data info", "pretrain",
    "fit", "merge", "eval" or None) picks the command-specific aliases."""
    recipe, pairs = _parse_args(list(args), command)
    cfg = OmegaConf.structured(RecipeConfig)
    OmegaConf.set_struct(cfg, True)
    OmegaConf.set_struct(cfg.policy, False)

    recipe_path = None
    if recipe:
        recipe_path = find_recipe(recipe)
    elif command in ("eval", "merge"):
        ckpt = next((v for k, v in pairs if k == "ckpt"), None)
        if ckpt:
            recipe_path = _resolved_from_run(ckpt)

    recipe_set: set[str] = set()
    data = _read_yaml(recipe_path) if recipe_path is not None else None
    module = _import_policy_module(data, pairs)
    if recipe_path is not None:
        where = f" (in {recipe_path})"
        flat = _flatten(data)
        for key, _ in flat:
            if key not in SCHEMA_KEYS and not key.startswith("policy."):
                if key in _GROUPS:
                    raise ConfigError(f"'{key}' is a section and needs a mapping{where}")
                raise _unknown_key(key, where)
        # policy.type first, so typed policy fields are read for the right class
        flat.sort(key=lambda kv: kv[0] != "policy.type")
        if "policy.type" in dict(flat):
            cfg.policy = {"type": dict(flat)["policy.type"]}
            OmegaConf.set_struct(cfg.policy, False)
        for key, value in flat:
            _set(cfg, key, value, from_str=False, where=where)
            recipe_set.add(key)
        if "name" not in data:
            cfg.name = recipe_path.stem

    for key, value in pairs:  # policy.type changes first (smoke shrinks the switched-to policy)
        if key == "policy.type":
            _check_key(key)
            _set_policy_type(cfg, value)

    # smoke: from the command line, else from the recipe
    smoke = bool(cfg.smoke)
    for key, value in pairs:
        if key == "smoke":
            smoke = convert("smoke", value)
    if smoke:
        cfg.smoke = True
        _apply_smoke(cfg, recipe_set)

    for key, value in pairs:  # then everything else in order
        if key == "policy.type":
            continue
        _set(cfg, key, value, from_str=True)
    if module is not None and cfg.policy.get("module") is not None:
        cfg.policy.module = module  # saved resolved: the run loads from any working directory

    _apply_preset(cfg, recipe_set | {k for k, _ in pairs})
    _resolve_ttrtc_time(cfg, {k for k, _ in pairs})

    suffix = "_smoke" if cfg.smoke else ""
    if cfg.data.dir is None:
        cfg.data.dir = f"data/{cfg.task.name}_{data_obs(cfg.task.obs)}{suffix}"
    if cfg.run_dir is None:
        cfg.run_dir = f"runs/{cfg.name}{suffix}"

    validate(cfg)
    return cfg


def _apply_preset(cfg: DictConfig, explicit: set[str]) -> None:
    """Fill the keys of ``remac.preset`` that the recipe and the command line left unset.
    ``remac.prefix_time`` only applies to policies with a denoising time (their config has a
    ``prefix_time`` field); for the others (ACT) the preset leaves it at "chunk"."""
    try:
        keys = preset_keys(str(cfg.remac.preset))
    except ValueError as ex:
        raise ConfigError(str(ex)) from None
    fields = _policy_field_defaults(cfg.policy.get("type"))
    for key, value in keys.items():
        if key in explicit:
            continue
        if key == "remac.prefix_time" and fields is not None and "prefix_time" not in fields:
            continue
        OmegaConf.update(cfg, key, value, merge=False)


def _resolve_ttrtc_time(cfg: DictConfig, command_line: set[str]) -> None:
    """Training-time RTC always gives the held rows the clean time, so its resolved config
    says ``remac.prefix_time: clean``; asking for ``chunk`` on the command line is refused
    (a recipe's, or an older ttrtc run's saved ``chunk``, is rewritten: it was never used)."""
    if cfg.remac.method != "ttrtc" or cfg.remac.prefix_time == "clean":
        return
    if "remac.prefix_time" in command_line:
        raise ConfigError(f"remac.method=ttrtc always trains and samples the held prefix rows at the clean "
                          f"time; drop remac.prefix_time={cfg.remac.prefix_time} (or use remac.method=remac)")
    cfg.remac.prefix_time = "clean"


def resolved_dict(cfg: DictConfig) -> dict:
    """The config as a plain dict (lists, no OmegaConf nodes), for saving with a run."""
    return OmegaConf.to_container(cfg, resolve=True, throw_on_missing=False)  # type: ignore[return-value]


class _Dumper(yaml.SafeDumper):
    pass


def _represent_list(dumper, data):
    flow = all(not isinstance(v, (dict, list)) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_Dumper.add_representer(list, _represent_list)


def to_yaml(cfg: DictConfig | dict) -> str:
    """Block-style YAML of the resolved config (lists of scalars inline)."""
    d = cfg if isinstance(cfg, dict) else resolved_dict(cfg)
    return yaml.dump(d, Dumper=_Dumper, sort_keys=False, default_flow_style=False)


def save_resolved(cfg: DictConfig, run_dir: str | Path) -> Path:
    """Write the resolved recipe to ``run_dir/recipe.yaml`` (what eval/merge start from)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / RESOLVED_NAME
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(to_yaml(cfg))
    os.replace(tmp, path)
    return path
