"""SPOT as a policy in a plain ManiSkill loop::

    env = make_env("SpotBlockStacking", control_mode="pd_joint_pos")
    policy = SpotPolicy.from_env(env)                     # the shipped models, this episode's goal
    obs, _ = env.reset(seed=0)
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        done = bool(terminated | truncated) or policy.done
    print(policy.result.success)

On the first call of an episode the policy takes the cloud from ``obs`` (a pointcloud observation,
batched torch or, under `CPUGymWrapper`, unbatched numpy) or renders one, plans, and from then on returns
one ``pd_joint_pos`` action (7 joint targets + gripper command) per call: the motion planner's
trajectories are planned segment by segment from the robot's current joints (the same generator
`drive.execute_step` drives), re-observing and replanning between steps as in `closed_loop`. When the plan
is finished (or failed) it holds the arm still and sets ``done``. ``result`` is the `ExecutionResult`
(``success`` from the env's ``evaluate()``): final once ``done``; if the loop stopped first (the env
terminates when the task succeeds, before the arm has retreated) it is the execution so far, judged
when read (so read it before the env resets), with reason "stopped_early". A new episode (the env's step
counter back at 0) starts a new plan, also without `reset`; ``history`` keeps the final result of every
episode the policy finished.

The policy reads the robot's joints from the env and renders clouds itself when it needs them, so the
loop's own observations may be cheap: inside ``with cheap_steps(env):`` every ``env.step`` skips the
cameras (~0.3 s a step otherwise on this CPU). Episode success works as usual with ManiSkill's wrappers
(`RecordEpisode`, ``success_once`` / ``success_at_end`` of ``ManiSkillVectorEnv(record_metrics=True)``).
It never reads the state observations' object poses.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from spot_maniskill.execution.closed_loop import (
    DEFAULT_DEVIATION_THRESHOLD,
    DEFAULT_MAX_REPLANS,
    ExecutionResult,
    PlannerFn,
    _evaluate,
    plan_actions,
)
from spot_maniskill.execution.executor import ExecutorConfig, StepExecutor
from spot_maniskill.execution.observe import render_cloud
from spot_maniskill.observation import cloud_from_observation
from spot_maniskill.planners.plan import Plan


class SpotPolicy:
    """Plan on the first `act` of an episode, then stream the executor's joint targets one per call."""

    def __init__(
        self,
        env,
        planner_fn: PlannerFn | None = None,
        plan: Plan | None = None,
        closed_loop: bool = True,
        max_replans: int = DEFAULT_MAX_REPLANS,
        deviation_threshold: float = DEFAULT_DEVIATION_THRESHOLD,
        config: ExecutorConfig | None = None,
        episode_planner: Callable[[Any], PlannerFn] | None = None,
    ):
        """``planner_fn(cloud) -> Plan``, or ``episode_planner(env) -> planner_fn`` called at the start of
        each episode (for a planner that depends on the episode's goal), or a fixed ``plan``."""
        if planner_fn is None and plan is None and episode_planner is None:
            raise ValueError("SpotPolicy needs a planner_fn, an episode_planner or a fixed plan")
        self.env = env
        self.planner_fn = planner_fn
        self.episode_planner = episode_planner
        self.fixed_plan = plan
        self.closed_loop = closed_loop
        self.max_replans = max_replans
        self.deviation_threshold = deviation_threshold
        self.executor = StepExecutor(env, config)
        self.history: list[ExecutionResult] = []
        self._gen = None
        self.reset()

    @classmethod
    def from_env(
        cls,
        env,
        planner: str = "spot",
        placement: str = "learned",
        object_suggester: str = "learned",
        deviation: str = "learned",
        disabled_priors: Iterable[str] = (),
        seed: int = 0,
        plan_budget: float | None = None,
        **options: Any,
    ) -> SpotPolicy:
        """SPOT with the shipped models for ``env``'s task (``planner``, ``placement``,
        ``object_suggester``, ``deviation`` and ``disabled_priors`` as in `pipeline.build_planner`). Each
        episode gets the planner of its goal (the scene's goal: stack order, reference plate), seeded with
        ``seed``; ``plan_budget`` bounds each planning call in seconds. ``options``: the other
        `SpotPolicy` arguments (``closed_loop``, ``max_replans``, ...)."""
        from spot_maniskill.pipeline import build_planner, with_reachability

        base = env.unwrapped
        if not base.obs_mode_struct.visual.position:
            raise ValueError(
                f"SpotPolicy renders point clouds: make the env with obs_mode='pointcloud' (got "
                f"{base.obs_mode!r}); `cheap_steps(env)` keeps the loop's own steps cheap"
            )
        if base.control_mode != "pd_joint_pos":
            raise ValueError(f"SpotPolicy acts in control_mode='pd_joint_pos' (got {base.control_mode!r})")
        off = tuple(disabled_priors)
        planners: dict[str, Any] = {}

        def episode_planner(env) -> PlannerFn:
            goal = env.unwrapped.episode_scene().goal  # the task's goal, not the scene's poses
            key = json.dumps(goal, sort_keys=True)
            if key not in planners:
                planners[key] = with_reachability(build_planner(
                    base.env_id, goal, planner, placement, object_suggester, deviation, off,
                    max_seconds=plan_budget,
                ), env)  # fmt: skip
            rng = np.random.default_rng(seed)
            return lambda cloud: planners[key].plan(cloud, rng)

        return cls(env, episode_planner=episode_planner, **options)

    def reset(self, obs: Any = None) -> None:
        """Start over for a new episode (the next `act` plans)."""
        self._gen = None
        self._partial: ExecutionResult | None = None
        self._result: ExecutionResult | None = None
        self.plan: Plan | None = None
        self.done = False
        self.n_actions = 0
        self.executor.gripper = 1.0

    @property
    def result(self) -> ExecutionResult | None:
        """The episode's `ExecutionResult`: final once ``done``, else the execution so far (None before
        the first action)."""
        if self._result is not None or self._partial is None:
            return self._result
        partial = copy.copy(self._partial)
        partial.reason = "stopped_early"
        return self._judge(partial)

    def _judge(self, result: ExecutionResult) -> ExecutionResult:
        result.env_steps = self.n_actions
        result.evaluation = _evaluate(self.env)
        result.success = bool(result.evaluation.get("success", False))
        return result

    def _cloud(self, obs: Any):
        base = self.env.unwrapped
        if isinstance(obs, dict) and "pointcloud" in obs:
            return cloud_from_observation(
                obs, base.segmentation_map(), base.object_class_names, self.executor.config.cloud
            )
        return render_cloud(self.env, self.executor.config.cloud)

    def _start(self, obs: Any) -> None:
        if self.episode_planner is not None:
            self.planner_fn = self.episode_planner(self.env)
        cloud = self._cloud(obs)
        self.plan = self.fixed_plan if self.fixed_plan is not None else self.planner_fn(cloud)
        self._partial = ExecutionResult(False, "", self.closed_loop)
        self._gen = plan_actions(
            self.executor,
            self.plan,
            cloud,
            self.planner_fn,
            self.closed_loop,
            self.max_replans,
            self.deviation_threshold,
            out=self._partial,
        )

    def _new_episode(self) -> bool:
        steps = getattr(self.env.unwrapped, "elapsed_steps", None)
        return self.n_actions > 0 and steps is not None and int(np.asarray(steps).reshape(-1)[0]) == 0

    def act(self, obs: Any = None) -> np.ndarray:
        if self._new_episode():
            self.reset(obs)
        if self.done:
            return self.executor.hold_action()
        if self._gen is None:
            self._start(obs)
        try:
            action = next(self._gen)
            self.n_actions += 1
            return action
        except StopIteration as stop:
            self._result = self._judge(stop.value)
            self.history.append(self._result)
            self.done = True
            return self.executor.hold_action()

    __call__ = act
