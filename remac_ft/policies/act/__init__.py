from remac_ft.policies.act.config import ACTConfig
from remac_ft.policies.act.model import ACTPolicy

__all__ = ["ACTConfig", "ACTPolicy"]
