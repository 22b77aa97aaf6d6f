"""Named planner configurations: SPOT and its baselines/ablations, and the `make_planner` factory.

``CONFIGS[name]`` is a `PlannerConfig`; each ablation differs from ``spot`` in exactly one switch:

| name | what changes |
|---|---|
| spot | weighted A*, f = g + 1.5 c h with c the cheapest root step cost, all four cost terms, lazy MDE scoring, duplicate detection, objects the suggester rules out (p < 0.2 / M) not expanded |
| beam | beam width 1: follow the child with the best heuristic (paper's "Beam Search") |
| greedy | beam width 1 ranked by f = g + h (GreedyRollout in SPOT's original code) |
| random_rollouts | child uniform among all candidates, roll out to the depth limit, repeat until the budget |
| no_object_suggester | uniform p(x \\| o) = 1/M instead of the object suggester |
| no_collision | collision term off (w_c = 0) |
| no_deviation | deviation term off (no MDE) |
| no_probability | probability term off (w_p = 0) |
| no_duplicate_detection | revisited arrangements are not pruned |
| no_object_pruning | every object but the last-moved one is expanded, whatever its probability (as in SPOT's original code) |
| unweighted | plain A*, f = g + h (as in SPOT's original code) |

The baselines inherit everything else from ``spot`` (random rollouts draw among the candidates of the
objects that survive pruning).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

from spot_maniskill.planners.collision import CollisionConfig
from spot_maniskill.planners.goal import GoalSpec


@dataclass(frozen=True)
class PlannerConfig:
    strategy: str = "astar"
    """"astar", "beam" (width 1) or "random_rollouts"."""
    beam_key: str = "h"
    """Beam ranking: "h" (paper) or "f" (GreedyRollout in SPOT's original code)."""
    k: int = 10
    """Suggestions per object (`build_planner` uses the task's: 10 stacking, 5 packing, 4 bussing)."""
    max_expansions: int = 200
    budget_objects: int | None = None
    """The movable-object count ``max_expansions`` is sized for: a problem with n > this many objects gets
    ``max_expansions * n / budget_objects`` expansions (its plans are longer and each expansion has more
    children). None: the budget is ``max_expansions`` whatever the count."""
    unreachable_goal_expansions: int = 50
    """Each goal dropped by the robot's reachability check (`Planner.reachability`) extends the node budget
    by this many expansions: the dropped goal spent its path's, and the way around it is often longer."""
    max_seconds: float | None = None
    """Wall-time budget of one planning call (None: expansions only). A search out of time stops with
    reason "time_budget"; off by default, since a time limit makes results depend on the machine."""
    max_depth: int | None = None
    """Moves in a plan at most. None: the paper's 6 up to four movable objects, 2 M for M beyond: block
    stacking's longest optimal plans (2 (M - 1) moves) and two moves of detour."""
    heuristic_weight: float = 1.0
    """f = g + heuristic_weight * move_cost * h; > 1 is weighted A* (fewer nodes, plans may be longer)."""
    move_cost: float | None = 1.0
    """What one unit of h (one move, for the move-counting heuristics) costs in g. None = measured: the
    cheapest step cost among the root's children (SPOT's moves cost ~1-2, mostly the probability and
    deviation terms, so h in plain move units under-weighs the heuristic)."""
    lazy_deviation: bool = True
    """A* only: push children with their cost without the (non-negative) deviation term and run the MDE
    when a child first reaches the front of the open list; re-queue it if its f grew. Same search order
    as eager scoring, up to ties; most generated children are never scored."""
    object_prune_ratio: float = 0.0
    """Objects whose suggested probability is below ``object_prune_ratio / M`` get no placement calls
    (the object suggester says they cannot move now); the most probable object is always kept."""
    max_goals: int = 1
    """Goals to collect before stopping (paper: m = 1 in simulation); the best by the task score wins."""
    action_cost: float = 0.01
    w_collision: float = 10.0
    w_deviation: float = 1.0
    w_probability: float = 1.0
    use_collision: bool = True
    use_deviation: bool = True
    use_object_suggester: bool = True
    duplicate_detection: bool = True
    dup_xy: float = 0.01
    """Position quantum (m) of an object's reference point for duplicate detection."""
    dup_angle: float = math.radians(10.0)
    """Yaw/tilt quantum (rad) for duplicate detection."""
    collision: CollisionConfig = field(default_factory=CollisionConfig)
    seed: int = 0

    def with_(self, **changes: Any) -> PlannerConfig:
        return replace(self, **changes)

    def expansion_budget(self, n_objects: int) -> int:
        """The node budget of a problem with ``n_objects`` movable objects (`budget_objects`)."""
        if self.budget_objects is None or n_objects <= self.budget_objects:
            return self.max_expansions
        return math.ceil(self.max_expansions * n_objects / self.budget_objects)

    def depth_limit(self, n_objects: int) -> int:
        """`max_depth` for a problem of ``n_objects`` movable objects."""
        if self.max_depth is not None:
            return self.max_depth
        return 6 if n_objects <= 4 else 2 * n_objects


SPOT = PlannerConfig(heuristic_weight=1.5, move_cost=None, object_prune_ratio=0.2)
CONFIGS: dict[str, PlannerConfig] = {
    "spot": SPOT,
    "beam": SPOT.with_(strategy="beam", beam_key="h"),
    "greedy": SPOT.with_(strategy="beam", beam_key="f"),
    "random_rollouts": SPOT.with_(strategy="random_rollouts"),
    "no_object_suggester": SPOT.with_(use_object_suggester=False),
    "no_collision": SPOT.with_(use_collision=False),
    "no_deviation": SPOT.with_(use_deviation=False),
    "no_probability": SPOT.with_(w_probability=0.0),
    "no_duplicate_detection": SPOT.with_(duplicate_detection=False),
    "no_object_pruning": SPOT.with_(object_prune_ratio=0.0),
    "unweighted": SPOT.with_(heuristic_weight=1.0, move_cost=1.0),
}


def make_planner(
    name: str,
    goal: GoalSpec,
    placement: Any,
    object_suggester: Any = None,
    deviation: Any = None,
    task_name: str = "",
    **overrides: Any,
):
    """A `Planner` for config ``name`` on ``goal`` with the given suggesters (no models are loaded here:
    `spot_maniskill.pipeline.build_planner` builds a task's planner with its learned models).

    ``object_suggester`` may be None for a config that does not use one (uniform), ``deviation`` None for
    no deviation cost. ``overrides`` replace config fields (e.g. ``max_goals=3``, ``k=3``, ``collision=``).
    """
    from spot_maniskill.planners.interfaces import UniformObjectSuggester, ZeroDeviation
    from spot_maniskill.planners.search import Planner

    if name not in CONFIGS:
        raise KeyError(f"unknown planner config {name!r}; known: {sorted(CONFIGS)}")
    config = CONFIGS[name].with_(**overrides) if overrides else CONFIGS[name]
    if object_suggester is None or not config.use_object_suggester:
        object_suggester = UniformObjectSuggester()
    if deviation is None:
        deviation = ZeroDeviation()
    return Planner(goal, config, placement, object_suggester, deviation, name=name, task_name=task_name)
