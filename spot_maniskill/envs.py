"""`make_env`: gym.make with the defaults this project runs on (CPU simulation and rendering)."""

from __future__ import annotations

import gymnasium as gym

from spot_maniskill.task import UnknownEnvError, resolve_env_id, task_ids

__all__ = ["UnknownEnvError", "make_env", "resolve_env_id", "task_ids"]


def make_env(name: str, **kwargs) -> gym.Env:
    """`gym.make` with point-cloud observations, CPU simulation and CPU rendering unless overridden."""
    defaults = dict(obs_mode="pointcloud", sim_backend="cpu", render_backend="cpu")
    return gym.make(resolve_env_id(name), **{**defaults, **kwargs})
