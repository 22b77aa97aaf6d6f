"""What ``env.step`` observes while the executor moves the arm, and segmented clouds rendered on demand.

Rendering a point cloud costs ~0.3 s per ``env.step`` on this CPU (two 256^2 cameras); `cheap_steps`
switches the env's step observations to ``state_dict`` while the arm moves, and `render_cloud` renders a
cloud on demand in either mode (the env must be made with ``obs_mode="pointcloud"`` so the cameras have
position and segmentation textures).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from spot_maniskill.cloud import SegmentedCloud
from spot_maniskill.observation import CloudConfig, cloud_from_observation


@contextlib.contextmanager
def step_obs_mode(env, mode: str | None) -> Iterator[None]:
    """Temporarily set what ``env.step``/``get_obs`` returns (e.g. ``"state_dict"``: no rendering); None
    leaves it alone. The structure of the pointcloud observation mode (its cameras) is unchanged."""
    base = env.unwrapped
    old = base._obs_mode
    if mode is not None:
        base._obs_mode = mode
    try:
        yield
    finally:
        base._obs_mode = old


def cheap_steps(env) -> contextlib.AbstractContextManager:
    """``with cheap_steps(env): ...`` steps without rendering the cameras."""
    return step_obs_mode(env, "state_dict")


def render_cloud(env, config: CloudConfig | None = None) -> SegmentedCloud:
    """Render the cameras now and segment the cloud (works while `cheap_steps` is active)."""
    config = config or CloudConfig()
    base = env.unwrapped
    if base.obs_mode_struct.visual.position is False:
        raise ValueError("render_cloud needs an env made with obs_mode='pointcloud'")
    with step_obs_mode(env, "pointcloud"):
        obs = base.get_obs()
    return cloud_from_observation(obs, base.segmentation_map(), base.object_class_names, config)
