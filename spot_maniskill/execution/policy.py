"""SPOT as a policy in a plain ManiSkill loop::

    env = make_env("SpotBlockStacking", control_mode="pd_joint_pos")
    policy = SpotPolicy(env, planner_fn=my_planner)      # planner_fn(cloud) -> Plan | None
    obs, _ = env.reset(seed=0)
    policy.reset(obs)
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        done = bool(terminated | truncated) or policy.done

On its first call the policy takes the cloud from ``obs`` (a pointcloud observation) or renders one,
plans, and from then on returns one ``pd_joint_pos`` action (7 joint targets + gripper command) per call:
the motion planner's trajectories are planned segment by segment from the robot's current joints (the
same generator `drive.execute_step` drives), re-observing and replanning between steps as in `closed_loop`.
When the plan is finished (or failed) it holds the arm still and sets ``done``; ``result`` then holds the
`ExecutionResult` (``success`` from the env's ``evaluate()``).

The policy reads the robot's joints from the env and renders clouds itself when it needs them, so the
loop's own observations may be cheap: inside ``with cheap_steps(env):`` every ``env.step`` skips the
cameras (~0.3 s a step otherwise on this CPU). Episode success works as usual with ManiSkill's wrappers
(`RecordEpisode`, ``success_once`` / ``success_at_end``).
"""

from __future__ import annotations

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
    """Plan on the first `act`, then stream the executor's joint targets one per call."""

    def __init__(
        self,
        env,
        planner_fn: PlannerFn | None = None,
        plan: Plan | None = None,
        closed_loop: bool = True,
        max_replans: int = DEFAULT_MAX_REPLANS,
        deviation_threshold: float = DEFAULT_DEVIATION_THRESHOLD,
        config: ExecutorConfig | None = None,
    ):
        if planner_fn is None and plan is None:
            raise ValueError("SpotPolicy needs a planner_fn or a fixed plan")
        self.env = env
        self.planner_fn = planner_fn
        self.fixed_plan = plan
        self.closed_loop = closed_loop
        self.max_replans = max_replans
        self.deviation_threshold = deviation_threshold
        self.executor = StepExecutor(env, config)
        self.reset()

    def reset(self, obs: Any = None) -> None:
        self._gen = None
        self.plan: Plan | None = None
        self.result: ExecutionResult | None = None
        self.done = False
        self.n_actions = 0
        self.executor.gripper = 1.0

    def _cloud(self, obs: Any):
        base = self.env.unwrapped
        if isinstance(obs, dict) and "pointcloud" in obs:
            return cloud_from_observation(
                obs, base.segmentation_map(), base.object_class_names, self.executor.config.cloud
            )
        return render_cloud(self.env, self.executor.config.cloud)

    def _start(self, obs: Any) -> None:
        cloud = self._cloud(obs)
        self.plan = self.fixed_plan if self.fixed_plan is not None else self.planner_fn(cloud)
        self._gen = plan_actions(
            self.executor,
            self.plan,
            cloud,
            self.planner_fn,
            self.closed_loop,
            self.max_replans,
            self.deviation_threshold,
        )

    def act(self, obs: Any = None) -> np.ndarray:
        if self.done:
            return self.executor.hold_action()
        if self._gen is None:
            self._start(obs)
        try:
            action = next(self._gen)
            self.n_actions += 1
            return action
        except StopIteration as stop:
            self.result = stop.value
            self.result.env_steps = self.n_actions
            self.result.evaluation = _evaluate(self.env)
            self.result.success = bool(self.result.evaluation.get("success", False))
            self.done = True
            return self.executor.hold_action()

    __call__ = act
