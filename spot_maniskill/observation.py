"""Observation -> `SegmentedCloud`: the only bridge from ManiSkill's pointcloud observation to the planner.

Uses the fused camera points (world frame) and their per-pixel actor segmentation; keeps the task's
objects under their stable ids and the supports (table, shelf) cropped to the workspace and voxel
subsampled; drops robot, ground and background. No simulator poses are read.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from spot_maniskill.cloud import TABLE_ID, CloudError, SegmentedCloud


@dataclass(frozen=True)
class CloudConfig:
    """Workspace crop for support points and subsampling voxel sizes (metres)."""

    workspace_min: tuple[float, float, float] = (-0.35, -0.4, -0.02)
    workspace_max: tuple[float, float, float] = (0.45, 0.4, 0.6)
    table_voxel: float = 0.02
    shelf_voxel: float = 0.01
    object_voxel: float | None = None


def voxel_subsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices of one point per occupied voxel (the first in input order), sorted."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    keys = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)


def cloud_from_observation(
    obs: dict,
    segmentation: dict[int, int],
    classes: dict[int, str],
    config: CloudConfig = CloudConfig(),
    env_index: int = 0,
) -> SegmentedCloud:
    """Build the planner's cloud from ``obs["pointcloud"]`` (``xyzw`` and ``segmentation``).

    ``segmentation`` maps simulator segmentation ids to object ids (negative ids are supports);
    ``classes`` maps object ids to class names (all known objects, visible or not).
    """
    pc = obs["pointcloud"]
    xyzw, seg = _numpy(pc["xyzw"]), _numpy(pc["segmentation"])
    if xyzw.ndim == 3:  # batched (ManiSkill's default); CPUGymWrapper unbatches a single env
        xyzw, seg = xyzw[env_index], seg[env_index]
    seg = seg[:, 0].astype(np.int64)
    valid = xyzw[:, 3] > 0
    xyz, seg = xyzw[valid, :3].astype(np.float32), seg[valid]
    lut_keys = np.array(sorted(segmentation), dtype=np.int64)
    lut_vals = np.array([segmentation[k] for k in lut_keys], dtype=np.int64)
    pos = np.searchsorted(lut_keys, seg)
    pos = np.clip(pos, 0, len(lut_keys) - 1)
    known = lut_keys[pos] == seg
    return segmented_cloud(xyz[known], lut_vals[pos[known]], classes, config)


def segmented_cloud(
    xyz: np.ndarray, ids: np.ndarray, classes: dict[int, str], config: CloudConfig = CloudConfig()
) -> SegmentedCloud:
    """The planner's cloud from world points ``xyz`` (N, 3) labelled with object ids ``ids`` (N,; negative:
    supports): supports cropped to the workspace and voxel subsampled, objects kept (or subsampled with
    ``config.object_voxel``)."""
    xyz, ids = np.asarray(xyz, dtype=np.float32), np.asarray(ids, dtype=np.int64)
    keep = []
    lo, hi = np.array(config.workspace_min), np.array(config.workspace_max)
    for oid in np.unique(ids):
        idx = np.flatnonzero(ids == oid)
        if oid < 0:
            inside = np.all((xyz[idx] >= lo) & (xyz[idx] <= hi), axis=1)
            idx = idx[inside]
            voxel = config.table_voxel if oid == TABLE_ID else config.shelf_voxel
            idx = idx[voxel_subsample(xyz[idx], voxel)]
        elif config.object_voxel:
            idx = idx[voxel_subsample(xyz[idx], config.object_voxel)]
        keep.append(idx)
    keep = np.sort(np.concatenate(keep)) if keep else np.zeros(0, dtype=np.int64)
    return SegmentedCloud(xyz[keep], ids[keep], dict(classes))


def observe(env, obs: dict | None = None, config: CloudConfig = CloudConfig()) -> SegmentedCloud:
    """Segmented cloud of sub-scene 0 of a SPOT env (``obs_mode="pointcloud"``); renders if obs is None."""
    base = env.unwrapped
    if obs is None:
        obs = base.get_obs()
    return cloud_from_observation(obs, base.segmentation_map(), base.object_class_names, config)


def require_visible(env, cloud: SegmentedCloud) -> None:
    """Raise `CloudError` naming every object of the scene that no camera sees (no points), and the
    cameras: nothing can be planned for an object the robot cannot see."""
    hidden = [f"{cls}#{i}" for i, cls in sorted(cloud.classes.items()) if i >= 0 and not cloud.mask(i).any()]
    if hidden:
        cameras = ", ".join(env.unwrapped.scene.sensors) or "none"
        raise CloudError(
            f"{', '.join(hidden)} not seen by any camera ({cameras}): move it into view or out of the scene"
        )


def time_observation(env, repeats: int = 5) -> float:
    """Median seconds of one rendered observation turned into a cloud."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        observe(env)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _numpy(x) -> np.ndarray:
    return x.cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
