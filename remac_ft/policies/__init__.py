"""The shipped chunking policies; importing this package registers them by ``policy_type``."""

from remac_ft.policies.act import ACTConfig, ACTPolicy
from remac_ft.policies.base import ChunkPolicy, PolicyConfig, ShapeMeta, TrainTerms, check_method, delay_mask, residual
from remac_ft.policies.diffusion import DiffusionConfig, DiffusionPolicy
from remac_ft.policies.flow import FlowConfig, FlowPolicy
from remac_ft.policies.registry import POLICY_REGISTRY, build_policy, policy_class, register_policy

for _cls in (FlowPolicy, DiffusionPolicy, ACTPolicy):
    register_policy(_cls)

__all__ = [
    "ACTConfig", "ACTPolicy", "ChunkPolicy", "DiffusionConfig", "DiffusionPolicy", "FlowConfig", "FlowPolicy",
    "POLICY_REGISTRY", "PolicyConfig", "ShapeMeta", "TrainTerms", "build_policy", "check_method", "delay_mask",
    "policy_class", "register_policy", "residual",
]
