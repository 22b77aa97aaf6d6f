"""The SPOT rearrangement environments; importing registers them with ManiSkill and gymnasium."""

from spot_maniskill.tasks.block_stacking import SpotBlockStackingEnv

__all__ = ["SpotBlockStackingEnv"]
