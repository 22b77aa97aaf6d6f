"""SPOT planning: A* over per-object point-cloud transformations, its baselines, costs and task goals.

Entry points: `make_planner(name, task, placement, object_suggester, deviation)` -> `Planner`;
`Planner.plan(cloud)` -> `Plan`; `make_task(env_id)` -> `TaskSpec`; `CONFIGS` (named configs).
"""

from spot_maniskill.planners.configs import CONFIGS, PlannerConfig, make_planner
from spot_maniskill.planners.heuristics import TASKS, TaskSpec, make_task
from spot_maniskill.planners.plan import Plan, PlanStep, SearchStats
from spot_maniskill.planners.search import Planner

__all__ = [
    "CONFIGS",
    "TASKS",
    "Plan",
    "PlanStep",
    "Planner",
    "PlannerConfig",
    "SearchStats",
    "TaskSpec",
    "make_planner",
    "make_task",
]
