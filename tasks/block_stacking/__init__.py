"""Block stacking: 5 cm cubes into stacks in a given order; three in one stack by default (SPOT's simulated task).

`TASK` is the task's definition: the env (`env.py`), the planner's goal on clouds (`goal.py`) and the
settings of the planner, the learned models and the executor.
"""

from spot_maniskill.learning.mde import MDELabels
from spot_maniskill.learning.modes import ModeSampling
from spot_maniskill.task import TaskDefinition
from spot_maniskill.tasks.block_stacking.config import ENV_ID, BlockStackingConfig
from spot_maniskill.tasks.block_stacking.env import SpotBlockStackingEnv
from spot_maniskill.tasks.block_stacking.goal import BlockStackingGoal, make_goal

TASK = TaskDefinition(
    env_id=ENV_ID,
    env_class=SpotBlockStackingEnv,
    make_goal=make_goal,
    scene_folder="block_stacking",
    placements_per_object=10,
    # Table picks at least 8 cm apart (the demos' block spacing, 1.6 block widths), picks on blocks 3 cm
    # as trained.
    mode_sampling=ModeSampling(table_radius=0.08),
    mde_labels=MDELabels(eps=1.0, clip_max=3.2, objects=3),  # the paper's, for three blocks
    snaps=("support_snap", "yaw_snap"),
    checks_reachability=True,
)

__all__ = ["TASK", "BlockStackingConfig", "BlockStackingGoal", "SpotBlockStackingEnv"]
