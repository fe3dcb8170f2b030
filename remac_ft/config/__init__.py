"""Recipes and ``key=value`` overrides -> one checked configuration (see ``loader``)."""

from remac_ft.config.loader import (
    COMMAND_ALIASES,
    COMMON_ALIASES,
    RESOLVED_NAME,
    SCHEMA_KEYS,
    SMOKE,
    ConfigError,
    available_recipes,
    check_async_pair,
    check_eval_pairs,
    chunk_size,
    find_recipe,
    load_config,
    recipe_description,
    resolved_dict,
    save_resolved,
    to_yaml,
    valid_horizons,
)
from remac_ft.config.schema import RecipeConfig

__all__ = [
    "COMMAND_ALIASES",
    "COMMON_ALIASES",
    "RESOLVED_NAME",
    "SCHEMA_KEYS",
    "SMOKE",
    "ConfigError",
    "RecipeConfig",
    "available_recipes",
    "check_async_pair",
    "check_eval_pairs",
    "chunk_size",
    "find_recipe",
    "load_config",
    "recipe_description",
    "resolved_dict",
    "save_resolved",
    "to_yaml",
    "valid_horizons",
]
