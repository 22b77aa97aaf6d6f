"""`make_env`: gym.make with the defaults this project runs on (CPU simulation and rendering)."""

from __future__ import annotations

import gymnasium as gym

from spot_maniskill.task import UnknownEnvError, resolve_env_id, task_ids

__all__ = ["UnknownEnvError", "make_env", "resolve_env_id", "task_ids"]


def make_env(name: str, **kwargs) -> gym.Env:
    """`gym.make` with point-cloud observations, CPU simulation and CPU rendering unless overridden."""
    defaults = dict(obs_mode="pointcloud", sim_backend="cpu", render_backend="cpu")
    return gym.make(resolve_env_id(name), **{**defaults, **kwargs})


_WORKER_ENVS: dict[tuple, gym.Env] = {}


def worker_env(name: str, **kwargs) -> gym.Env:
    """The `make_env` env of this process for these arguments, made on first use and kept: a benchmark or
    generator worker runs many items on one simulator (creating one costs seconds). Items reset it with
    ``options={"reconfigure": True}`` so that no item's result depends on the ones run before it."""
    key = (resolve_env_id(name), tuple(sorted((k, repr(v)) for k, v in kwargs.items())))
    if key not in _WORKER_ENVS:
        _WORKER_ENVS[key] = make_env(name, **kwargs)
    return _WORKER_ENVS[key]
