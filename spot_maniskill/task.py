"""One definition object per rearrangement task, and the registry of them.

A task package under ``spot_maniskill.tasks`` (block stacking, table bussing, constrained packing, or one
you add) exports a `TaskDefinition`: the ManiSkill env class, how to build the planner's goal from a scene
goal, and every setting the planner, the learned models and the executor use for that task. The env, the
planner, the learning code and the executor read it from here; nothing else is keyed by env id.

    from spot_maniskill.task import get_task
    task = get_task("SpotTableBussing")           # short name or full id
    goal = task.make_goal({"reference": 0})       # heuristic and goal test on clouds

Hand-written rules that shape what the planner proposes or accepts are named priors
(`spot_maniskill.priors`); a definition lists the ones its task uses, each of which a user can turn off.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from spot_maniskill.priors import PRIORS, UnknownPriorError

if TYPE_CHECKING:
    from spot_maniskill.learning.mde import MDELabels
    from spot_maniskill.learning.modes import ModeSampling
    from spot_maniskill.learning.refinement import PlacementRefiner
    from spot_maniskill.planners.goal import GoalSpec
    from spot_maniskill.planners.oracles import OracleConfig


class UnknownEnvError(ValueError):
    pass


@dataclass(frozen=True)
class TaskDefinition:
    """Everything spot-maniskill knows about one task besides its env's simulation code."""

    env_id: str
    """The registered ManiSkill / gymnasium id, e.g. ``SpotBlockStacking-v1``."""
    env_class: type
    make_goal: Callable[..., GoalSpec]
    """``make_goal(scene_goal=None, **params)``: the planner's heuristic and goal test on clouds for a
    scene's ``goal`` dict (stack order, reference plate, ...); ``params`` override its fields."""
    scene_folder: str
    """Sub-folder of ``assets/scenes`` holding the task's shipped suites."""
    placements_per_object: int = 10
    """k, the placement suggestions per object per expansion."""
    max_expansions: int = 200
    """The search's node budget (`PlannerConfig.max_expansions`): a search that finds nothing within it
    reports "no plan"."""
    budget_objects: int | None = None
    """The object count ``max_expansions`` is sized for; more objects get a proportionally larger budget
    (`PlannerConfig.budget_objects`; None: fixed)."""
    collision: Mapping[str, Any] = field(default_factory=dict)
    """`CollisionConfig` fields of the task's voxel grid (its workspace size)."""
    uses_deviation: bool = True
    """Whether SPOT plans this task with a learned model deviation estimator."""
    executor: Mapping[str, Any] = field(default_factory=dict)
    """`ExecutorConfig` fields that differ from the defaults for this task."""
    mode_sampling: ModeSampling | None = None
    """How the dense placement head turns its distribution into k modes (None: the checkpoint's defaults)."""
    mde_labels: MDELabels | None = None
    """ε and clipping of the deviation labels (`learning.mde.deviation_label`)."""
    feasibility: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    """Prior name -> the `CollisionConfig` fields that prior sets (search-time pruning rules)."""
    snaps: tuple[str, ...] = ()
    """The learned placement suggester's generic snap priors this task uses (``support_snap``,
    ``yaw_snap``)."""
    refiners: Mapping[str, PlacementRefiner] = field(default_factory=dict)
    """Prior name -> a task-specific rewrite the learned placement suggester applies to its proposals."""
    oracle: OracleConfig | None = None
    """The geometric upper-bound baseline's settings for this task (None: its defaults)."""
    judge_episode: Callable[..., dict[str, Any]] | None = None
    """Extra rules on an episode, ``judge_episode(initial_cloud, plan, execution_result or None, scene) ->
    {name: value}`` (packing's stricter Points2Plans rule)."""
    episode_rules: tuple[str, ...] = ()
    """The bool entries of `judge_episode`; the benchmark reports each ``name`` as ``exec_<mode>_<name>``
    (success and the rule) beside plain success."""
    checks_reachability: bool = False
    """Whether a plan that will be executed must pass the robot's reachability check at every step
    (`StepExecutor.reachable`, `pipeline.with_reachability`): block stacking, whose towers of five or six
    blocks can block the arm from a block beside them."""

    @property
    def short_name(self) -> str:
        return self.env_id.rsplit("-", 1)[0]

    @property
    def priors(self) -> tuple[str, ...]:
        """The named priors this task uses: placement snaps and refiners, then feasibility rules."""
        return (*self.snaps, *self.refiners, *self.feasibility)

    def check_priors(self, names: Iterable[str]) -> None:
        """Raise `UnknownPriorError` for a name that is no prior at all (a prior another task uses is fine:
        turning it off here changes nothing)."""
        for name in names:
            if name not in PRIORS:
                raise UnknownPriorError(f"unknown prior {name!r}; known: {', '.join(sorted(PRIORS))}")

    def collision_fields(self, disabled: Iterable[str] = ()) -> dict[str, Any]:
        """`CollisionConfig` fields: the grid, plus the fields of every feasibility prior not disabled."""
        off = set(disabled)
        fields = dict(self.collision)
        for name, values in self.feasibility.items():
            if name not in off:
                fields.update(values)
        return fields

    def placement_refiners(self, disabled: Iterable[str] = ()) -> list[PlacementRefiner]:
        off = set(disabled)
        return [r for name, r in self.refiners.items() if name not in off]


_TASKS: dict[str, TaskDefinition] = {}


def register_task(task: TaskDefinition) -> TaskDefinition:
    """Add a task definition (its env must already be registered with ManiSkill); idempotent per id."""
    known = _TASKS.get(task.env_id)
    if known is not None and known is not task:
        raise ValueError(f"a different task is already registered as {task.env_id!r}")
    _TASKS[task.env_id] = task
    return task


def task_ids() -> tuple[str, ...]:
    _ensure_builtin()
    return tuple(_TASKS)


def get_task(name: str) -> TaskDefinition:
    """The definition for a full id (``SpotTableBussing-v1``) or its short name (``SpotTableBussing``)."""
    _ensure_builtin()
    for env_id, task in _TASKS.items():
        if name in (env_id, task.short_name):
            return task
    short = ", ".join(t.short_name for t in _TASKS.values())
    raise UnknownEnvError(f"unknown environment {name!r}; known: {short} (with or without -v1)")


def resolve_env_id(name: str) -> str:
    return get_task(name).env_id


def _ensure_builtin() -> None:
    import spot_maniskill.tasks  # noqa: F401  (registers the shipped tasks explicitly)
