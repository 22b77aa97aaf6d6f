"""The SPOT rearrangement tasks, one package each; importing registers their envs with ManiSkill and
gymnasium and their definitions with `spot_maniskill.task`."""

from spot_maniskill.task import register_task
from spot_maniskill.tasks import block_stacking, constrained_packing, table_bussing

for _package in (block_stacking, constrained_packing, table_bussing):
    register_task(_package.TASK)

__all__ = ["block_stacking", "constrained_packing", "table_bussing"]
