"""Environment ids, short names and a `make_env` with the defaults this project runs on (CPU sim and render)."""

from __future__ import annotations

import gymnasium as gym

import spot_maniskill.tasks  # noqa: F401  (registers the environments)

ENV_IDS = ("SpotBlockStacking-v1", "SpotConstrainedPacking-v1", "SpotTableBussing-v1")


class UnknownEnvError(ValueError):
    pass


def resolve_env_id(name: str) -> str:
    """Accept a full id (``SpotTableBussing-v1``) or its short name (``SpotTableBussing``)."""
    for env_id in ENV_IDS:
        if name in (env_id, env_id.rsplit("-", 1)[0]):
            return env_id
    short = ", ".join(e.rsplit("-", 1)[0] for e in ENV_IDS)
    raise UnknownEnvError(f"unknown environment {name!r}; known: {short} (with or without -v1)")


def make_env(name: str, **kwargs) -> gym.Env:
    """`gym.make` with point-cloud observations, CPU simulation and CPU rendering unless overridden."""
    defaults = dict(obs_mode="pointcloud", sim_backend="cpu", render_backend="cpu")
    return gym.make(resolve_env_id(name), **{**defaults, **kwargs})
