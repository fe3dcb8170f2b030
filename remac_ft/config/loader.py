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

Recipes are looked up as ``remac_ft.config.recipes`` says; the semantic checks that follow
the merge are ``remac_ft.config.checks``. ``eval`` and ``merge`` with ``ckpt=RUN`` and no
``recipe=`` start from the resolved recipe the run saved (``recipe.yaml`` in RUN,
RUN/remac, RUN/base or RUN/merged), if there is one.

Override values
---------------
``a.b.c=VALUE`` sets any schema key. OmegaConf's structured config types it: the typed
node converts the string (``5`` for an int, ``true``/``yes``/``1`` for a bool) or refuses it,
and the refusal names the key and the type. On top of that the command line has a little
syntax of its own: list keys take a comma list (``eval.methods=naive,te``,
``eval.delays=0,1,2``) or YAML list syntax (``[0,1,2]``); ``null``/``none`` sets an optional
key to None; ``task.image_size`` also takes ``HxW`` (``120x160``); ``eval.horizons`` is
``all`` or a list of h. ``policy.KEY=VALUE`` sets any key of the policy section (a YAML
value, or a comma list for a list field); the section is typed by the policy class's own
config dataclass after merging and checked by its ``PolicyConfig.from_dict``
(``remac_ft.config.policy_section``).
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
trace=FILE      eval.trace                   eval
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
overrides win, but after a command-line ``policy=TYPE``, so it shrinks the switched-to
policy. ``task.episode_len`` is *not* shrunk: the scripted demonstrators hand the cube over
at step ~310 of 400, so shorter episodes produce no successful demonstrations.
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
from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import ValidationError

# the names other modules import from the loader stay importable here (F401: re-exported)
from remac_ft.config.checks import (  # noqa: F401
    DELAY_MODELS,
    EVAL_METHODS,
    check_async_pair,
    check_eval_pairs,
    valid_horizons,
    validate,
)
from remac_ft.config.errors import ConfigError, type_name, unwrap
from remac_ft.config.policy_section import chunk_size, policy_field_defaults  # noqa: F401
from remac_ft.config.presets import preset_keys
from remac_ft.config.checks import AUTO_PRESET
from remac_ft.config.recipes import available_recipes, find_recipe, read_recipe, recipe_description, recipe_dirs  # noqa: F401
from remac_ft.config.schema import RecipeConfig
from remac_ft.envs.layouts import data_obs

_type_name = type_name  # the CLI's help lists the keys with it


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
    "eval": {"episodes": "eval.episodes", "seed": "eval.seed", "workers": "eval.workers", "trace": "eval.trace"},
    "score": {"seed": "eval.seed", "samples": "eval.offline_samples"},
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
    "a2c2.train.max_steps": 20,
    "a2c2.train.val_every": 10,
    "a2c2.train.batch_size": 16,
    "a2c2.train.optim.warmup_steps": 2,
    "a2c2.hidden": [32, 64],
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
_GROUPS = {k.rsplit(".", i)[0] for k in SCHEMA_KEYS for i in range(1, k.count(".") + 1)}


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


# ----------------------------------------------------------------------------- values
# OmegaConf's typed nodes convert and check each value ("5" -> 5 for an int field, "yes" ->
# True for a bool, "abc" for an int is a ValidationError). By hand stays only what our
# command-line syntax adds: none/null, comma lists, HxW, quotes, and eval.horizons.

_NULLS = ("null", "none", "~")
_HXW = re.compile(r"\s*(\d+)\s*[xX]\s*(\d+)\s*")


def _strip_quotes(s: str) -> str:
    s = s.strip()
    if len(s) >= 2 and s[0] == s[-1] and s[0] in "'\"":
        return s[1:-1]
    return s


def _split_list(s: str) -> list:
    """A command-line list: YAML list syntax, or comma-separated items."""
    s = s.strip()
    if s.startswith("["):
        try:
            v = yaml.safe_load(s)
        except yaml.YAMLError as e:
            raise ConfigError(f"cannot parse list {s!r}: {e}") from None
        return v if isinstance(v, list) else [v]
    if s == "":
        return []
    return [_strip_quotes(p) for p in s.split(",")]


def _yaml(s: str):
    try:
        return yaml.safe_load(s)
    except yaml.YAMLError:
        return s


def _horizons(value):
    """eval.horizons: "all", or a list of int (a comma list, YAML list, or one h)."""
    if isinstance(value, str) and value.strip().lower() == "all":
        return "all"
    items = _split_list(value) if isinstance(value, str) else value if isinstance(value, (list, tuple)) else [value]
    try:
        return OmegaConf.to_container(ListConfig(items, element_type=int))
    except ValidationError:
        raise ConfigError(f"eval.horizons expects 'all' or a list of int, got {value!r}") from None


def _value(key: str, value, from_str: bool):
    """``value`` (a command-line string when ``from_str``, else a recipe's YAML value) in a
    form the typed node of schema key ``key`` takes; the node converts or refuses it."""
    if key == "eval.horizons":
        return _horizons(value)
    t = SCHEMA_KEYS[key]
    inner, optional = unwrap(t)
    if from_str:
        value = value.strip()
        if value.lower() in _NULLS and (optional or inner is not str):  # logger=none stays "none"
            value = None
        elif inner is str:
            value = _strip_quotes(value)
        elif inner is Any:
            value = _yaml(value)
    if value is None:
        if optional:
            return None
        raise ConfigError(f"{key} expects {type_name(t)}, got null")
    if typing.get_origin(inner) is list:
        if isinstance(value, str):
            m = _HXW.fullmatch(value) if key == "task.image_size" else None
            return [m[1], m[2]] if m else _split_list(value)
        if not isinstance(value, (list, tuple)):
            return [value]
    return value


def _policy_value(value: str, field_default):
    """A command-line policy value: YAML (``policy.dim=64`` -> 64), or a comma list for a
    field whose default is a list; the policy's config class types it later."""
    s = value.strip()
    if isinstance(field_default, (list, tuple)) and not s.startswith("[") and s.lower() not in _NULLS:
        return [_yaml(p) for p in _split_list(s)]
    return _yaml(s)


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
    """Set one key; OmegaConf types it, and a refused value names the key and the type."""
    _check_key(key)
    if key.startswith("policy."):
        name = key[len("policy."):]
        if from_str:
            value = _policy_value(value, (policy_field_defaults(cfg.policy.get("type")) or {}).get(name))
        OmegaConf.update(cfg.policy, name, value, merge=False)
        return
    try:
        OmegaConf.update(cfg, key, _value(key, value, from_str), merge=False)
    except ValidationError:
        raise ConfigError(f"{key} expects {type_name(SCHEMA_KEYS[key])}, got {value!r}{where}") from None
    except ConfigError as e:
        raise ConfigError(f"{e}{where}") from None


def _set_policy_type(cfg: DictConfig, new_type: str) -> None:
    new_type = _strip_quotes(str(new_type))
    old = dict(OmegaConf.to_container(cfg.policy, resolve=True))
    if old.get("type") == new_type:
        return
    keep = {"type": new_type}
    defaults = policy_field_defaults(new_type)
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
    fields = dict(policy_field_defaults(cfg.policy.get("type")) or {})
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

    recipe_path, from_run = None, False
    if recipe:
        recipe_path = find_recipe(recipe)
    elif command in ("eval", "merge", "score"):
        ckpt = next((v for k, v in pairs if k == "ckpt"), None)
        if ckpt:
            recipe_path = _resolved_from_run(ckpt)
            from_run = recipe_path is not None

    recipe_set: set[str] = set()
    data = read_recipe(recipe_path) if recipe_path is not None else None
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

    for key, value in pairs:  # smoke: from the command line, else from the recipe
        if key == "smoke":
            _set(cfg, key, value, from_str=True)
    if cfg.smoke:  # a run's resolved recipe already holds its final (suffixed) paths
        _apply_smoke(cfg, set() if from_run else recipe_set)

    for key, value in pairs:  # then everything else in order
        if key == "policy.type":
            continue
        _set(cfg, key, value, from_str=True)
    if module is not None and cfg.policy.get("module") is not None:
        cfg.policy.module = module  # saved resolved: the run loads from any working directory

    _apply_preset(cfg, recipe_set | {k for k, _ in pairs})
    _resolve_ttrtc_time(cfg, {k for k, _ in pairs})

    suffix = "_smoke" if cfg.smoke else ""
    if cfg.data.dir is None and cfg.task.name == "dataset" and command not in ("data info", "data export"):
        raise ConfigError("task.name=dataset trains on your own dataset: set data.dir=PATH (a LeRobot v3 root "
                          "with meta/info.json, or a folder of HDF5 episodes)")
    if cfg.data.dir is None:
        cfg.data.dir = f"data/{cfg.task.name}_{data_obs(cfg.task.obs)}{suffix}"
    if cfg.run_dir is None:
        cfg.run_dir = f"runs/{cfg.name}{suffix}"

    validate(cfg)
    return cfg


def _apply_preset(cfg: DictConfig, explicit: set[str]) -> None:
    """Fill the keys of ``remac.preset`` that the recipe and the command line left unset.
    ``remac.prefix_time`` only applies to policies with a denoising time (their config has a
    ``prefix_time`` field); for the others (ACT) the preset leaves it at "chunk".
    ``auto`` sets nothing here: each of its candidates resolves its own preset (remac_ft.auto)."""
    if str(cfg.remac.preset) == AUTO_PRESET:
        return
    try:
        keys = preset_keys(str(cfg.remac.preset), cfg.policy.get("type"))
    except ValueError as ex:
        raise ConfigError(str(ex)) from None
    fields = policy_field_defaults(cfg.policy.get("type"))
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
