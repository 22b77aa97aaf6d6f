"""Driving the executor's action generators with ``env.step`` (blocking execution)."""

from __future__ import annotations

import time
from collections.abc import Generator
from typing import Any

import numpy as np

from spot_maniskill.cloud import SegmentedCloud
from spot_maniskill.execution.executor import ExecutorConfig, StepExecutor, StepResult
from spot_maniskill.execution.observe import step_obs_mode


def drive(env, actions: Generator[np.ndarray, None, Any], cheap: bool = True) -> tuple[Any, int, float]:
    """Step ``env`` with every action of the generator; returns (its return value, env steps, seconds in
    ``env.step``). With ``cheap`` the steps return ``state_dict`` observations (no rendering)."""
    n, t_env = 0, 0.0
    with step_obs_mode(env, "state_dict" if cheap else None):
        try:
            action = next(actions)
            while True:
                t0 = time.perf_counter()
                env.step(action)
                t_env += time.perf_counter() - t0
                n += 1
                action = next(actions)
        except StopIteration as stop:
            return stop.value, n, t_env


def execute_step(
    env,
    cloud: SegmentedCloud,
    object_id: int,
    T: np.ndarray,
    step_index: int = 0,
    executor: StepExecutor | None = None,
    config: ExecutorConfig | None = None,
) -> StepResult:
    """Blocking: execute <object_id, T> observed in ``cloud``; never raises on a planning failure."""
    executor = executor or StepExecutor(env, config)
    t0 = time.perf_counter()
    result, n, t_env = drive(env, executor.step_actions(cloud, object_id, T, step_index))
    result.timings["motion"] = t_env
    result.timings["total"] = time.perf_counter() - t0
    result.env_steps = n
    return result
