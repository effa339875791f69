"""byot_ray: Bootstrap Your Own Teacher (online multi-game policy distillation) on Ray."""

__version__ = "0.1.0"
