"""Constrained packing: four blocks of random sizes onto a small shelf (SPOT's task after Points2Plans).

`TASK` is the task's definition: the env (`env.py`), the planner's goal on clouds (`goal.py`), the shelf
(`shelf.py`), the shelf-compaction prior (`compaction.py`), Points2Plans' strict rule (`strict_rule.py`)
and the settings of the planner, the learned models and the executor. Beside them: the configs
(`config.py`), the board packer (`packing.py`), the footprint rules on true poses (`layout.py`), the scene
sampler (`samplers.py`) and the shipped scenes (`suites.py`).
"""

from spot_maniskill.learning.mde import MDELabels
from spot_maniskill.planners.oracles import OracleConfig
from spot_maniskill.task import TaskDefinition
from spot_maniskill.tasks.constrained_packing.compaction import ShelfCompactionRefiner, ShelfPacker
from spot_maniskill.tasks.constrained_packing.config import ENV_ID, ConstrainedPackingConfig
from spot_maniskill.tasks.constrained_packing.env import SpotConstrainedPackingEnv
from spot_maniskill.tasks.constrained_packing.goal import ConstrainedPackingGoal, make_goal
from spot_maniskill.tasks.constrained_packing.strict_rule import judge_episode

TASK = TaskDefinition(
    env_id=ENV_ID,
    env_class=SpotConstrainedPackingEnv,
    make_goal=make_goal,
    scene_folder="constrained_packing",
    placements_per_object=5,
    collision={"size_xy": 0.8},
    uses_deviation=False,  # the paper plans packing without an MDE
    # The packed blocks' 2 cm finger gaps are narrower than the inflated obstacle points, so the vertical
    # grasp and place moves are not checked against them, and the fingers open only 12 mm wider than the
    # block at release instead of sweeping into its neighbours.
    executor={"unchecked_descents": True, "release_margin": 0.012},
    mde_labels=MDELabels(eps=1.0, clip_max=3.2),
    snaps=("support_snap", "yaw_snap"),
    refiners={"shelf_compaction": ShelfCompactionRefiner()},
    oracle=OracleConfig(shelf_packer=ShelfPacker()),
    judge_episode=judge_episode,
    episode_rules=("strict",),
)

__all__ = ["TASK", "ConstrainedPackingConfig", "ConstrainedPackingGoal", "SpotConstrainedPackingEnv"]
