"""Execute a whole SPOT plan, open loop or closed loop (re-observe after every step, replan on deviation).

Closed loop: after each step the cloud is re-observed and compared, object by object (the smaller
directed mean nearest-neighbour distance, robust to occlusion changes), with the plan's predicted cloud
for that step (``plan.cloud_after(k)``; for a plan without clouds, the executed-from cloud with the moved
object transformed). When a step failed or some
object deviates by more than ``deviation_threshold``, ``planner_fn(cloud)`` is asked for a new plan from the
new observation and execution continues with it (at most ``max_replans`` times). Open loop executes the
steps one after the other and stops at the first failed step.

Execution success is the env's own ``evaluate()["success"]`` at the end (simulator truth: judging only),
once the objects are at rest: the arm holds still for up to ``settle_steps`` control steps while they move
(a tall stack still swaying when the arm stops is judged when it has stopped, standing or fallen).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from spot_maniskill.cloud import SegmentedCloud
from spot_maniskill.execution.drive import drive
from spot_maniskill.execution.executor import ExecutorConfig, StepExecutor, StepResult
from spot_maniskill.execution.observe import render_cloud
from spot_maniskill.geometry import chamfer_distance
from spot_maniskill.planners.plan import Plan, PlanStep, SearchStats
from spot_maniskill.serialization import jsonable

DEFAULT_MAX_REPLANS = 5
"""Replans allowed per episode (failed steps and deviations together): a 5-step bussing plan whose every
step leaves a partial-view deviation must not run out of them."""

PlannerFn = Callable[[SegmentedCloud], "Plan | None"]
AfterStep = Callable[[Any, StepResult], None]
BeforeStep = Callable[[Plan, int, int], None]
"""``before_step(plan, k, index)``: step ``k`` of ``plan`` is about to run, the episode's ``index``-th."""

DEFAULT_SETTLE_STEPS = 40
"""Control steps (2 s at 20 Hz) the arm may hold still after the last motion for the objects to come to rest
before success is judged."""

DEFAULT_DEVIATION_THRESHOLD = 0.01
"""Per-object deviation (m, `object_deviations`) that triggers a replan; a good pick-and-place of a 5 cm
block leaves about 2 mm (partial views of the moved block), untouched objects under 1 mm."""


@dataclass
class ExecutionResult:
    """Outcome of a plan execution (`to_dict` / `to_json` for files)."""

    success: bool
    reason: str
    """"done" (all steps executed), "no_plan", "step_failed", "replan_failed", "max_replans", "episode_budget"."""
    closed_loop: bool
    steps: list[StepResult] = field(default_factory=list)
    replans: list[dict[str, Any]] = field(default_factory=list)
    env_steps: int = 0
    timings: dict[str, float] = field(default_factory=dict)
    """Seconds: execution (steps incl. planning/observing), replanning (planner_fn), total."""
    evaluation: dict[str, Any] = field(default_factory=dict)
    """The env's ``evaluate()`` flags at the end."""
    settle_steps: int = 0
    """Control steps the arm held still after the last motion until the objects were at rest."""
    plan_lengths: list[int] = field(default_factory=list)
    """Length of the initial plan and of each replanned one."""

    @property
    def n_replans(self) -> int:
        return len(self.replans)

    def to_dict(self) -> dict[str, Any]:
        return jsonable(
            {
                "success": self.success,
                "reason": self.reason,
                "closed_loop": self.closed_loop,
                "n_replans": self.n_replans,
                "env_steps": self.env_steps,
                "timings": self.timings,
                "evaluation": self.evaluation,
                "settle_steps": self.settle_steps,
                "plan_lengths": self.plan_lengths,
                "steps": [s.to_dict() for s in self.steps],
                "replans": self.replans,
            }
        )

    def to_json(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=1))
        return path


def remember_occluded(
    observed: SegmentedCloud, predicted: SegmentedCloud
) -> tuple[SegmentedCloud, list[int]]:
    """Object permanence for the closed loop: objects the new view misses entirely (a bowl under a plate
    put on it like a lid) keep their predicted points, since nothing seen says they moved. Returns the
    completed cloud and the ids filled in."""
    filled = [i for i in observed.missing_objects() if i in predicted.movable_ids]
    if not filled:
        return observed, []
    keep = np.isin(predicted.object_ids, filled)
    cloud = SegmentedCloud(
        np.concatenate([observed.points, predicted.points[keep]]),
        np.concatenate([observed.object_ids, predicted.object_ids[keep]]),
        observed.classes,
    )
    return cloud, filled


def object_deviations(observed: SegmentedCloud, predicted: SegmentedCloud) -> dict[int, float]:
    """Deviation per movable object present in the prediction: the smaller of the two directed mean
    nearest-neighbour distances (m, `chamfer_distance` with ``reduction="min"``, in float32), so that a bowl
    whose inside a cup now hides does not count as moved; inf if the object vanished from view."""
    out = {}
    for oid in predicted.movable_ids:
        seen, expected = observed.object_points(oid), predicted.object_points(oid)
        if len(seen) == 0:
            out[oid] = float("inf")
            continue
        out[oid] = chamfer_distance(seen, expected, squared=False, reduction="min", dtype=np.float32)
    return out


def plan_from_actions(
    cloud: SegmentedCloud, actions: list[tuple[int, np.ndarray]], task: str = "", config: str = "hand"
) -> Plan:
    """A `Plan` of the given <object, T> steps with predicted clouds (for hand-made or scripted plans)."""
    steps, predicted, cur = [], [], cloud
    for oid, T in actions:
        T = np.asarray(T, dtype=np.float64)
        steps.append(PlanStep(int(oid), cloud.classes.get(int(oid), "?"), T))
        cur = cur.transform_object(int(oid), T)
        predicted.append(cur.points)
    stats = SearchStats(found=True, reason="hand", path_length=len(steps))
    return Plan(task, config, steps, stats, initial=cloud, predicted=predicted)


def _predicted(plan: Plan, k: int, executed_from: SegmentedCloud, step: PlanStep) -> SegmentedCloud:
    if plan.initial is not None and len(plan.predicted) >= k + 1:
        return plan.cloud_after(k + 1)
    return executed_from.transform_object(step.object_id, step.transform)


def plan_actions(
    executor: StepExecutor,
    plan: Plan,
    cloud: SegmentedCloud | None = None,
    planner_fn: PlannerFn | None = None,
    closed_loop: bool = True,
    max_replans: int = DEFAULT_MAX_REPLANS,
    deviation_threshold: float = DEFAULT_DEVIATION_THRESHOLD,
    after_step: AfterStep | None = None,
    max_seconds: float | None = None,
    out: ExecutionResult | None = None,
    before_step: BeforeStep | None = None,
) -> Generator[np.ndarray, None, ExecutionResult]:
    """The actions of a whole plan execution; returns the `ExecutionResult` (without ``success``). With
    ``max_seconds``, no replan starts once the episode has run that long (reason "episode_budget").
    ``out``: the result to fill step by step (so a caller stopped early still holds the steps so far)."""
    t0 = time.perf_counter()
    env = executor.env
    out = out if out is not None else ExecutionResult(False, "", closed_loop)
    executor.failed_grasps.clear()  # a new episode: grasps that failed in an earlier one say nothing
    t_replan = 0.0
    if plan is None or not plan.found:
        out.reason = "no_plan"
        return out
    if cloud is None:
        cloud = plan.initial if plan.initial is not None else executor.observe()
    out.plan_lengths.append(len(plan))
    k, index = 0, 0
    while k < len(plan.steps):
        step = plan.steps[k]
        if before_step is not None:
            before_step(plan, k, index)
        result = yield from executor.step_actions(cloud, step.object_id, step.transform, index)
        out.steps.append(result)
        out.env_steps += result.env_steps
        index += 1
        if after_step is not None:
            after_step(env, result)
            result.cloud = None
        new_cloud = result.cloud if result.cloud is not None else executor.observe()
        predicted = _predicted(plan, k, cloud, step)
        new_cloud, result.occluded = remember_occluded(new_cloud, predicted)
        result.cloud = new_cloud
        result.deviation = object_deviations(new_cloud, predicted)
        worst = max(result.deviation.values(), default=0.0)
        cloud = new_cloud
        need = (not result.ok) or worst > deviation_threshold
        if not closed_loop:
            if not result.ok:
                out.reason = "step_failed"
                break
            k += 1
            continue
        if not need:
            k += 1
            continue
        why = result.reason if not result.ok else f"deviation {worst:.4f} m"
        if planner_fn is None:
            if not result.ok:
                out.reason = "step_failed"
                break
            k += 1
            continue
        if out.n_replans >= max_replans:
            out.reason = "max_replans"
            break
        if max_seconds is not None and time.perf_counter() - t0 > max_seconds:
            out.reason = "episode_budget"
            break
        t1 = time.perf_counter()
        new_plan = planner_fn(cloud)
        dt = time.perf_counter() - t1
        t_replan += dt
        found = new_plan is not None and new_plan.found
        out.replans.append(
            {
                "after_step": index - 1,
                "why": why,
                "found": found,
                "length": len(new_plan) if found else None,
                "seconds": dt,
            }
        )
        if not found:
            out.reason = "replan_failed"
            break
        plan, k = new_plan, 0
        out.plan_lengths.append(len(plan))
    else:
        out.reason = "done"
    out.timings = {"replanning": t_replan, "total": time.perf_counter() - t0}
    out.timings["execution"] = out.timings["total"] - t_replan
    return out


def judge_at_rest(env, executor: StepExecutor, settle_steps: int = DEFAULT_SETTLE_STEPS) -> tuple[dict, int]:
    """The env's evaluation once no object moves (its ``is_static``) or it succeeds, the arm held still
    for at most ``settle_steps`` control steps; (flags, steps held)."""
    flags, n = _evaluate(env), 0
    while n < settle_steps and not flags.get("success", False) and not flags.get("is_static", True):
        env.step(executor.hold_action())
        flags, n = _evaluate(env), n + 1
    return flags, n


def _evaluate(env) -> dict[str, Any]:
    info = env.unwrapped.evaluate()
    flags = {}
    for k, v in info.items():
        try:
            flags[k] = np.asarray(v.cpu() if hasattr(v, "cpu") else v).reshape(-1)[0].item()
        except Exception:
            continue
    return flags


def execute_plan(
    env,
    plan: Plan | None,
    planner_fn: PlannerFn | None = None,
    closed_loop: bool = True,
    max_replans: int = DEFAULT_MAX_REPLANS,
    deviation_threshold: float = DEFAULT_DEVIATION_THRESHOLD,
    cloud: SegmentedCloud | None = None,
    executor: StepExecutor | None = None,
    config: ExecutorConfig | None = None,
    after_step: AfterStep | None = None,
    max_seconds: float | None = None,
    before_step: BeforeStep | None = None,
    settle_steps: int = DEFAULT_SETTLE_STEPS,
) -> ExecutionResult:
    """Blocking execution of ``plan`` from the env's current state (``cloud``: the observation it was
    planned from; default the plan's initial cloud, else a fresh render). ``plan=None`` with a
    ``planner_fn`` plans from a fresh observation first. ``after_step(env, step_result)`` runs after each
    step, before the re-observation (tests use it to disturb the scene), ``before_step(plan, k, index)``
    before each (the recorder captions the video with it). ``max_seconds``: the episode's budget for
    execution and replanning (`plan_actions`). Success is judged at rest (`judge_at_rest`, at most
    ``settle_steps``)."""
    t0 = time.perf_counter()
    executor = executor or StepExecutor(env, config)
    t_plan = 0.0
    if plan is None and planner_fn is not None:
        cloud = cloud or render_cloud(env, executor.config.cloud)
        t1 = time.perf_counter()
        plan = planner_fn(cloud)
        t_plan = time.perf_counter() - t1
    gen = plan_actions(
        executor,
        plan,
        cloud,
        planner_fn,
        closed_loop,
        max_replans,
        deviation_threshold,
        after_step,
        max_seconds,
        before_step=before_step,
    )
    result, n, t_env = drive(env, gen)
    result.env_steps = n
    result.timings["motion"] = t_env
    result.timings["initial_planning"] = t_plan
    result.evaluation, result.settle_steps = judge_at_rest(env, executor, settle_steps)
    result.env_steps += result.settle_steps
    result.timings["total"] = time.perf_counter() - t0
    result.success = bool(result.evaluation.get("success", False))
    return result
