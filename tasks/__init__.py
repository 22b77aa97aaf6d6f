"""The SPOT rearrangement environments; importing registers them with ManiSkill and gymnasium."""

from spot_maniskill.tasks.block_stacking import SpotBlockStackingEnv
from spot_maniskill.tasks.constrained_packing import SpotConstrainedPackingEnv

__all__ = ["SpotBlockStackingEnv", "SpotConstrainedPackingEnv"]
