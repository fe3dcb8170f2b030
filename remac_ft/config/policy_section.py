"""The recipe's ``policy`` section, typed by the policy's own config dataclass.

The schema leaves ``policy`` free-form (``RecipeConfig.policy: Any``): which keys exist and
of what type depends on ``policy.type`` (``ACTConfig``, ``FlowConfig``, a plugin's own).
Here the registered policy's config class is looked up and, once everything is merged,
OmegaConf's structured config of that class types the keys the recipe and the command line
set, so that ``policy.dim=64`` is an int and ``policy.dim=wide`` is refused, naming the key.
The section keeps only the keys that were set (a saved recipe does not spell out the
policy's defaults); the config class's ``from_dict`` then rejects unknown keys.
"""

from __future__ import annotations

import dataclasses
import typing

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException, ValidationError

from remac_ft.config.errors import ConfigError, type_name

#: keys of the policy section that are not the policy config's fields: the type, and the
#: module that registers it (``policy.module=mypkg.policy``; see remac_ft.policies.registry)
POLICY_META_KEYS = ("type", "module")


def policy_config_class(policy_type: str):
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


def policy_field_defaults(policy_type) -> dict | None:
    """Field name -> default of the policy's config class (None when it is not known)."""
    cc = policy_config_class(str(policy_type)) if policy_type else None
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
    d = policy_field_defaults(cfg.policy.get("type"))
    if d and "chunk_size" in d:
        return int(d["chunk_size"])
    return None


def _plain(value):
    if OmegaConf.is_config(value):
        value = OmegaConf.to_container(value, resolve=True)
    return list(value) if isinstance(value, tuple) else value


def type_policy_section(cfg: DictConfig, config_class) -> None:
    """Convert each set policy key to its field's type in ``config_class`` (OmegaConf: an int
    for a float field becomes a float, "8" for an int field 8) or raise ConfigError naming
    the key, the type and the class. A plugin's config that OmegaConf cannot hold (a field
    type it does not support) is left to ``config_class.from_dict``."""
    try:
        typed = OmegaConf.structured(config_class)
        hints = typing.get_type_hints(config_class)
    except (OmegaConfBaseException, NameError, TypeError):
        return
    for name in list(cfg.policy):
        if name in POLICY_META_KEYS or name not in typed:
            continue
        value = cfg.policy[name]
        try:
            OmegaConf.update(typed, name, value, merge=False)
        except ValidationError:
            got = "null" if value is None else repr(_plain(value))
            raise ConfigError(f"policy.{name} expects {type_name(hints[name])}, got {got} "
                              f"({config_class.__name__})") from None
        cfg.policy[name] = _plain(typed[name])
