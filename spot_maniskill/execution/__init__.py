"""Executing SPOT plans on the Panda: point-cloud grasps (`grasps`), ManiSkill's motion planner
(`motion`), one pick-and-place step as a generator of joint targets (`executor`), stepping the env with
such generators (`drive`), what the env's steps observe and clouds rendered on demand (`observe`), whole
plans open/closed loop (`closed_loop`) and SPOT as a step-by-step policy (`policy`)."""

from spot_maniskill.execution.closed_loop import ExecutionResult, execute_plan, plan_from_actions
from spot_maniskill.execution.drive import execute_step
from spot_maniskill.execution.executor import ExecutorConfig, StepExecutor, StepResult
from spot_maniskill.execution.grasps import Grasp, GraspConfig, GraspError, grasp_candidates
from spot_maniskill.execution.observe import cheap_steps, render_cloud
from spot_maniskill.execution.policy import SpotPolicy

__all__ = [
    "ExecutionResult",
    "ExecutorConfig",
    "Grasp",
    "GraspConfig",
    "GraspError",
    "SpotPolicy",
    "StepExecutor",
    "StepResult",
    "cheap_steps",
    "execute_plan",
    "execute_step",
    "grasp_candidates",
    "plan_from_actions",
    "render_cloud",
]
