"""Policy classes by name, so a checkpoint's ``policy_type`` rebuilds the right class.

A policy joins in one of three ways, all ending in ``register_policy``:

* the three shipped classes register themselves when ``remac_ft.policies`` is imported;
* a user's module that decorates its class with ``@register_policy`` registers it when
  imported (the recipe key ``policy.module=mypkg.policy`` imports it for the CLI);
* an installed package declares the class under the entry-point group
  ``remac_ft.policies`` (``mine = "mypkg.policy:MyPolicy"`` in its ``pyproject.toml``);
  the entry point is loaded the first time that type is looked up, so installing the
  package is all a user does, and nothing else is imported at start-up.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import os
import sys
from pathlib import Path

from remac_ft.policies.base import ChunkPolicy, ShapeMeta

POLICY_REGISTRY: dict[str, type[ChunkPolicy]] = {}

#: the entry-point group a package declares its policies under
ENTRY_POINT_GROUP = "remac_ft.policies"

HOW_TO_REGISTER = (
    "to add a policy, decorate its ChunkPolicy subclass with @register_policy and either set "
    "policy.module=your.module (or a path to a .py file) in the recipe, or declare it in your "
    f"package's pyproject.toml: [project.entry-points.\"{ENTRY_POINT_GROUP}\"] mine = \"mypkg.policy:MyPolicy\""
)


class UnknownPolicyError(ValueError):
    """A policy type that no registered class, no module and no entry point provides."""


class PolicyPluginError(ValueError):
    """A ``policy.module`` or an entry point that cannot be imported or holds no policy."""


def register_policy(cls: type[ChunkPolicy]) -> type[ChunkPolicy]:
    """Class decorator: ``@register_policy class MyPolicy(ChunkPolicy): policy_type = "mine"``."""
    if not cls.policy_type:
        raise ValueError(f"{cls.__name__} needs a non-empty policy_type class attribute")
    POLICY_REGISTRY[cls.policy_type] = cls
    return cls


def _entry_points(name: str | None = None) -> list:
    eps = importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
    return [ep for ep in eps if name is None or ep.name == name]


def plugin_names() -> list[str]:
    """The policy types that installed packages declare (loaded or not)."""
    return sorted({ep.name for ep in _entry_points()})


def _load_entry_point(ep) -> None:
    where = f"entry point {ep.name} = {ep.value} (group {ENTRY_POINT_GROUP}"
    dist = getattr(ep, "dist", None)
    where += f", package {dist.name})" if dist is not None else ")"
    try:
        obj = ep.load()
    except Exception as e:  # ImportError, AttributeError, or the user's module failing
        raise PolicyPluginError(f"{where} failed to load: {type(e).__name__}: {e}") from e
    if isinstance(obj, type) and issubclass(obj, ChunkPolicy):
        if obj.policy_type != ep.name:
            raise PolicyPluginError(
                f"{where} names {obj.__name__}, whose policy_type is {obj.policy_type!r}: "
                f"the entry point's name must equal the class's policy_type"
            )
        register_policy(obj)
    elif ep.name not in POLICY_REGISTRY:  # a module (or anything) that should have registered it
        raise PolicyPluginError(
            f"{where} loaded {obj!r}, which is not a ChunkPolicy subclass and registered no policy "
            f"of type {ep.name!r}; point it at the class (\"mypkg.policy:MyPolicy\")"
        )


def import_policy_module(spec: str) -> str:
    """Import the module that registers a policy: a dotted name (looked up on sys.path,
    then in the working directory) or a path to a ``.py`` file. Returns the spec a run
    saves so that it imports from any working directory: a file's absolute path, the name
    of a module on sys.path, and for a top-level module found only in the working
    directory, its file's absolute path."""
    spec = str(spec).strip()
    if not spec:
        raise PolicyPluginError("policy.module is empty; give a module name (mypkg.policy) or a .py file")
    if spec.endswith(".py") or os.sep in spec or "/" in spec:
        path = Path(spec).expanduser().resolve()
        if not path.is_file():
            raise PolicyPluginError(f"policy.module={spec}: no such file ({path})")
        name = f"remac_ft_user_policy_{path.stem}"
        if name in sys.modules and getattr(sys.modules[name], "__file__", None) == str(path):
            return str(path)
        loader_spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(loader_spec)
        sys.modules[name] = module
        try:
            loader_spec.loader.exec_module(module)
        except Exception as e:
            del sys.modules[name]
            raise PolicyPluginError(f"policy.module={spec} failed to import: {type(e).__name__}: {e}") from e
        return str(path)
    try:
        importlib.import_module(spec)
        return spec
    except ModuleNotFoundError as e:
        cwd = os.getcwd()
        if e.name and spec.split(".")[0] == e.name.split(".")[0] and cwd not in sys.path:
            sys.path.append(cwd)  # `remac-ft` is a console script: the cwd is not on sys.path
            try:
                module = importlib.import_module(spec)
            except ModuleNotFoundError:
                pass
            else:
                file = getattr(module, "__file__", None)
                return str(Path(file).resolve()) if "." not in spec and file else spec
        raise PolicyPluginError(
            f"policy.module={spec}: {e}; install the package, put its folder on PYTHONPATH, "
            f"or give the path of the .py file"
        ) from e
    except Exception as e:
        raise PolicyPluginError(f"policy.module={spec} failed to import: {type(e).__name__}: {e}") from e


def unknown_policy_message(policy_type: str) -> str:
    import difflib

    known = sorted(set(POLICY_REGISTRY) | set(plugin_names()))
    near = difflib.get_close_matches(str(policy_type), known, n=1)
    hint = f"; did you mean {near[0]}?" if near else ""
    return f"unknown policy type {policy_type!r}{hint} (registered: {', '.join(known)}); {HOW_TO_REGISTER}"


def policy_class(policy_type: str) -> type[ChunkPolicy]:
    """The class of ``policy_type``: registered, else from its entry point, else an error."""
    import remac_ft.policies  # noqa: F401  (registers the shipped classes)

    if policy_type not in POLICY_REGISTRY:
        for ep in _entry_points(policy_type):
            _load_entry_point(ep)
            break
    if policy_type not in POLICY_REGISTRY:
        raise UnknownPolicyError(unknown_policy_message(policy_type))
    return POLICY_REGISTRY[policy_type]


def build_policy(policy_type: str, config: dict, shape_meta: ShapeMeta) -> ChunkPolicy:
    cls = policy_class(policy_type)
    return cls(cls.config_class.from_dict(config), shape_meta)
