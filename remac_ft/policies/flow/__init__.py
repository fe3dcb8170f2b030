from remac_ft.policies.flow.config import FlowConfig
from remac_ft.policies.flow.model import FlowPolicy

__all__ = ["FlowConfig", "FlowPolicy"]
