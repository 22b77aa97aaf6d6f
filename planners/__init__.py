"""SPOT planning: A* over per-object point-cloud transformations, its baselines and costs.

Entry points: `make_planner(name, goal, placement, object_suggester, deviation)` -> `Planner`;
`Planner.plan(cloud)` -> `Plan`; `CONFIGS` (named configs); `GoalSpec`, the interface of a task's
heuristic and goal on clouds (the goals themselves live with their tasks). Nothing here loads a learned
model: `spot_maniskill.pipeline.build_planner` builds a task's planner with them.
"""

from spot_maniskill.planners.configs import CONFIGS, PlannerConfig, make_planner
from spot_maniskill.planners.goal import GoalSpec, GoalValues
from spot_maniskill.planners.plan import Plan, PlanStep, SearchStats
from spot_maniskill.planners.search import Planner

__all__ = [
    "CONFIGS",
    "GoalSpec",
    "GoalValues",
    "Plan",
    "PlanStep",
    "Planner",
    "PlannerConfig",
    "SearchStats",
    "make_planner",
]
