from remac_ft.policies.diffusion.config import DiffusionConfig
from remac_ft.policies.diffusion.model import DiffusionPolicy

__all__ = ["DiffusionConfig", "DiffusionPolicy"]
