"""Building a task's planner with its learned models, and writing a plan's outputs: the glue the
command-line tools share.

`build_planner(env_id, goal)` is the one way to get a planner for a task: it reads the task's definition
(`spot_maniskill.task.get_task`) for the goal, k, the collision grid, the named priors and the learned
models' settings, and loads the shipped checkpoints. It sees the scene's goal only, never its poses.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from spot_maniskill.planners.collision import CollisionConfig
from spot_maniskill.planners.configs import CONFIGS, make_planner
from spot_maniskill.planners.interfaces import UniformObjectSuggester, ZeroDeviation
from spot_maniskill.planners.oracles import GeometricPlacementOracle, OracleConfig
from spot_maniskill.planners.plan import Plan
from spot_maniskill.planners.search import Planner
from spot_maniskill.planners.visualize import plot_plan_strip, render_graph
from spot_maniskill.task import get_task

OBJECT_SUGGESTERS = ("learned", "uniform")
DEVIATIONS = ("learned", "teleport", "none")
"""``learned``: the task's shipped MDE (``mde.pt``); ``teleport``: table bussing's MDE trained on labels that
teleported a dish and left its load behind to drop (``mde_teleport.pt``), so it scores moving a loaded plate
no higher than a free one; ``none``: no deviation cost."""
PLACEMENTS = ("learned", "dense", "taxposed", "oracle")
"""``learned``: the task's default placement checkpoint, the dense head (it scores better than
TAXPose-D-lite, `benchmarks/results/model_metrics`); ``dense`` / ``taxposed``: that model's checkpoint
(``dense_head.pt`` / ``taxposed.pt``); ``oracle``: the geometric upper-bound baseline
(`GeometricPlacementOracle`), which reads the cloud only but hand-codes the task."""
PLACEMENT_FILES = {"learned": "dense_head", "dense": "dense_head", "taxposed": "taxposed"}
DEVIATION_FILES = {"learned": "mde", "teleport": "mde_teleport"}


class UnknownPlannerError(ValueError):
    pass


def check_choices(planner: str, placement: Any, object_suggester: Any, deviation: Any) -> None:
    """Raise `UnknownPlannerError` naming the first unknown planner or model name."""
    if planner not in CONFIGS:
        raise UnknownPlannerError(f"unknown planner {planner!r}; known: {', '.join(sorted(CONFIGS))}")
    for value, allowed, what in (
        (placement, PLACEMENTS, "placement suggester"),
        (object_suggester, OBJECT_SUGGESTERS, "object suggester"),
        (deviation, DEVIATIONS, "deviation estimator"),
    ):
        if isinstance(value, str) and value not in allowed:
            raise UnknownPlannerError(f"unknown {what} {value!r}; known: {', '.join(allowed)}")


def placement_suggester(
    env_id: str, placement: str = "learned", disabled_priors: Iterable[str] = (), checkpoint_dir=None
):
    """The task's placement suggester by name (`PLACEMENTS`), with the task's snaps, refiners and mode
    sampling except the priors in ``disabled_priors``."""
    from spot_maniskill.learning.loading import load_placement_suggester

    task = get_task(env_id)
    if placement == "oracle":
        return GeometricPlacementOracle(task.oracle or OracleConfig())
    off = set(disabled_priors)
    return load_placement_suggester(
        task.env_id,
        PLACEMENT_FILES[placement],
        checkpoint_dir,
        yaw_snap="yaw_snap" in task.snaps and "yaw_snap" not in off,
        support_snap="support_snap" in task.snaps and "support_snap" not in off,
        refiners=task.placement_refiners(off),
        modes=task.mode_sampling,
    )


def build_planner(
    env_id: str,
    goal: Mapping[str, Any] | None = None,
    planner: str = "spot",
    placement: Any = "learned",
    object_suggester: Any = "learned",
    deviation: Any = "learned",
    disabled_priors: Iterable[str] = (),
    checkpoint_dir=None,
    models: str = "sim",
    **overrides: Any,
) -> Planner:
    """A planner for the task ``env_id`` (full id or short name) and a scene's ``goal`` dict.

    ``placement`` / ``object_suggester`` / ``deviation`` are names (`PLACEMENTS`, `OBJECT_SUGGESTERS`,
    `DEVIATIONS`; learned models load from the checkpoints of the model set ``models``, `MODEL_SETS`, or
    from ``checkpoint_dir``) or suggester objects. ``disabled_priors`` names task priors to turn off
    (`spot_maniskill.priors`). ``overrides`` replace `PlannerConfig` fields."""
    from spot_maniskill.learning.loading import (
        load_deviation_estimator,
        load_object_suggester,
        model_set_dir,
    )

    task = get_task(env_id)
    check_choices(planner, placement, object_suggester, deviation)
    if checkpoint_dir is None:
        checkpoint_dir = model_set_dir(models)
    off = frozenset(disabled_priors)
    task.check_priors(off)
    config = CONFIGS[planner]
    if isinstance(placement, str):
        placement = placement_suggester(task.env_id, placement, off, checkpoint_dir)
    if object_suggester == "learned":
        object_suggester = (
            load_object_suggester(task.env_id, checkpoint_dir) if config.use_object_suggester else None
        )
    elif object_suggester == "uniform":
        object_suggester = UniformObjectSuggester()
    if isinstance(deviation, str):
        use = deviation != "none" and config.use_deviation and task.uses_deviation
        deviation = (
            load_deviation_estimator(task.env_id, DEVIATION_FILES[deviation], checkpoint_dir)
            if use
            else ZeroDeviation()
        )
    overrides.setdefault("k", task.placements_per_object)
    overrides.setdefault("max_expansions", task.max_expansions)
    overrides.setdefault("budget_objects", task.budget_objects)
    overrides.setdefault("collision", CollisionConfig(**task.collision_fields(off)))
    return make_planner(
        planner,
        task.make_goal(goal),
        placement,
        object_suggester,
        deviation,
        task_name=task.env_id,
        **overrides,
    )


def with_reachability(planner: Planner, env, enabled: bool = True) -> Planner:
    """``planner`` with the robot's reachability check in ``env`` (`StepExecutor.reachable`: IK of every
    step's poses against the predicted cloud, from the robot's model alone) where its task asks for one
    (`TaskDefinition.checks_reachability`) and ``enabled``; for planners whose plans will be executed."""
    if enabled and get_task(planner.task_name).checks_reachability:
        from spot_maniskill.execution.executor import StepExecutor

        planner.reachability = StepExecutor(env)
    return planner


def write_plan_outputs(plan: Plan, out: Path, pictures: bool = True) -> dict[str, str]:
    """plan.json (+ clouds npz), stats.json, and pictures: search graph, plan graph, predicted-cloud strip."""
    out.mkdir(parents=True, exist_ok=True)
    files = {"plan": str(plan.to_json(out / "plan.json"))}
    (out / "stats.json").write_text(json.dumps(plan.to_dict()["stats"], indent=1))
    files["stats"] = str(out / "stats.json")
    if pictures:
        files["search_graph"] = str(render_graph(plan, out / "search_graph.png", which="search"))
        files["plan_graph"] = str(render_graph(plan, out / "plan_graph.png", which="plan"))
        if plan.found:
            files["plan_strip"] = str(plot_plan_strip(plan, out / "plan_strip.png"))
    return files
