"""ConfigError, and the type names its messages use.

In a module of its own so that the loader, the checks and the policy-section helpers can
all raise it without importing each other. The CLI maps a ConfigError to exit status 2.
"""

from __future__ import annotations

import typing
from typing import Any


class ConfigError(ValueError):
    """A recipe or override that cannot be used; the message says which key and why."""


def unwrap(t) -> tuple[Any, bool]:
    """(inner type, optional?) of an annotation."""
    if typing.get_origin(t) is typing.Union:
        args = [a for a in typing.get_args(t) if a is not type(None)]
        return args[0], True
    return t, False


def type_name(t) -> str:
    """An annotation in words: ``int``, ``a list of int``, ``str or null``, ``any value``."""
    inner, opt = unwrap(t)
    if typing.get_origin(inner) in (list, tuple):
        el = (typing.get_args(inner) or (Any,))[0]
        s = f"a list of {getattr(el, '__name__', 'values')}"
    elif inner is Any:
        s = "any value"
    else:
        s = getattr(inner, "__name__", str(inner))
    return s + " or null" if opt else s
