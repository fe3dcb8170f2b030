"""Where recipes live: ``recipe=NAME`` lookup, the listing ``remac-ft ls`` prints, reading one.

Recipes are searched in ``$REMAC_FT_RECIPES`` (one or more directories separated by
``os.pathsep``), then ``./recipes``, then the ``recipes/`` folder of the repository this
package lives in (editable installs); ``recipe=path/to/file.yaml`` names a file directly.
"""

from __future__ import annotations

import difflib
import os
from pathlib import Path

import yaml

from remac_ft.config.errors import ConfigError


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
    """A recipe file by name (``available_recipes``) or by path; ConfigError naming the
    nearest name and every available one."""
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


def read_recipe(path: Path) -> dict:
    """The recipe file's mapping; ConfigError for invalid YAML or a non-mapping."""
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({e})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a recipe must be a mapping of keys, got {type(data).__name__}")
    return data
