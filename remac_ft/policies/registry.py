"""Policy classes by name, so a checkpoint's ``policy_type`` rebuilds the right class.

A user's own policy joins with ``register_policy``; the three shipped classes register
themselves when ``remac_ft.policies`` is imported.
"""

from __future__ import annotations

from remac_ft.policies.base import ChunkPolicy, ShapeMeta

POLICY_REGISTRY: dict[str, type[ChunkPolicy]] = {}


def register_policy(cls: type[ChunkPolicy]) -> type[ChunkPolicy]:
    """Class decorator: ``@register_policy class MyPolicy(ChunkPolicy): policy_type = "mine"``."""
    if not cls.policy_type:
        raise ValueError(f"{cls.__name__} needs a non-empty policy_type class attribute")
    POLICY_REGISTRY[cls.policy_type] = cls
    return cls


def policy_class(policy_type: str) -> type[ChunkPolicy]:
    import remac_ft.policies  # noqa: F401  (registers the shipped classes)

    if policy_type not in POLICY_REGISTRY:
        raise ValueError(
            f"unknown policy type {policy_type!r}; registered: {', '.join(sorted(POLICY_REGISTRY))}"
        )
    return POLICY_REGISTRY[policy_type]


def build_policy(policy_type: str, config: dict, shape_meta: ShapeMeta) -> ChunkPolicy:
    cls = policy_class(policy_type)
    return cls(cls.config_class.from_dict(config), shape_meta)
