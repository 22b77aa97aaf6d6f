"""The SPOT rearrangement environments; importing registers them with ManiSkill and gymnasium."""

from spot_maniskill.tasks.block_stacking import SpotBlockStackingEnv
from spot_maniskill.tasks.constrained_packing import SpotConstrainedPackingEnv
from spot_maniskill.tasks.table_bussing import SpotTableBussingEnv

__all__ = ["SpotBlockStackingEnv", "SpotTableBussingEnv", "SpotConstrainedPackingEnv"]
