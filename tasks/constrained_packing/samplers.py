"""Constrained packing's scene sampler without a simulator: block sizes that pack on the shelf
(`sample_block_sizes`, checked by `packing.pack_rows`) and upright table poses beside it
(`sample_table_poses`), or the packed poses themselves (`sample_packing_scene`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from spot_maniskill import se3
from spot_maniskill.scene import Scene, SceneError, SceneObject
from spot_maniskill.tasks.constrained_packing.config import (
    BLOCK_CLASS,
    ENV_ID,
    GOAL_TYPE,
    ConstrainedPackingConfig,
)
from spot_maniskill.tasks.constrained_packing.packing import pack_rows
from spot_maniskill.tasks.constrained_packing.shelf import ShelfConfig

SAMPLERS = ("random", "goal")


def sample_block_sizes(
    cfg: ConstrainedPackingConfig, shelf: ShelfConfig, rng: np.random.Generator
) -> tuple[list[tuple[float, float, float]], dict]:
    """Block sizes uniform in the config's ranges, resampled until `pack_rows` packs them."""
    ranges = np.array([cfg.size_x_range, cfg.size_y_range, cfg.size_z_range])
    for _ in range(cfg.max_size_tries):
        sizes = [
            tuple(float(v) for v in rng.uniform(ranges[:, 0], ranges[:, 1])) for _ in range(cfg.n_blocks)
        ]
        packing = pack_rows(sizes, shelf, cfg.layout)
        if packing is not None:
            return sizes, packing
    raise RuntimeError(
        f"no packable size set in {cfg.max_size_tries} draws: the board is too small for the ranges"
    )


def footprint_radius(size: Sequence[float]) -> float:
    return 0.5 * float(np.hypot(size[0], size[1]))


def sample_table_poses(
    sizes: Sequence[Sequence[float]], cfg: ConstrainedPackingConfig, rng: np.random.Generator
) -> list[list[float]]:
    """Random upright poses on the table beside the shelf: either side, random yaw, bounding circles apart."""
    for _ in range(cfg.max_pose_tries):
        placed: list[tuple[np.ndarray, float]] = []
        poses = []
        for s in sizes:
            r = footprint_radius(s)
            for _ in range(cfg.max_pose_tries):
                side = 1.0 if rng.random() < 0.5 else -1.0
                xy = np.array([rng.uniform(*cfg.table_x_range), side * rng.uniform(*cfg.table_abs_y_range)])
                if all(np.linalg.norm(xy - c) >= r + rc + cfg.table_clearance for c, rc in placed):
                    break
            else:
                break
            placed.append((xy, r))
            q = se3.yaw_quat(rng.uniform(0.0, 2.0 * np.pi))
            poses.append([float(xy[0]), float(xy[1]), 0.5 * float(s[2]), *map(float, q)])
        if len(poses) == len(sizes):
            return poses
    raise RuntimeError(
        "could not place the blocks on the table; widen table_*_range or lower table_clearance"
    )


def sample_packing_scene(
    cfg: ConstrainedPackingConfig,
    shelf: ShelfConfig,
    rng: np.random.Generator,
    sampler: str = "random",
    geometry: tuple[SceneObject, ...] | None = None,
    env_id: str = ENV_ID,
) -> Scene:
    """A scene: sizes (drawn, or kept from ``geometry``) and poses (``"random"``: on the table; ``"goal"``:
    packed on the shelf by `pack_rows`). ``meta["packing"]`` records the packed layout (None if the given
    geometry does not pack)."""
    if sampler not in SAMPLERS:
        raise ValueError(f"unknown sampler {sampler!r} (choose from {', '.join(SAMPLERS)})")
    if geometry is None:
        sizes, packing = sample_block_sizes(cfg, shelf, rng)
    else:
        sizes = [tuple(o.size) for o in geometry]
        packing = pack_rows(sizes, shelf, cfg.layout)
    if sampler == "goal":
        if packing is None:
            raise SceneError("sampler='goal': these block sizes do not pack on the shelf")
        poses = packing["poses"]
    else:
        poses = sample_table_poses(sizes, cfg, rng)
    objects = tuple(
        SceneObject(i, BLOCK_CLASS, tuple(s), tuple(p)) for i, (s, p) in enumerate(zip(sizes, poses))
    )
    meta = {"sampler": sampler, "packing": packing}
    # The board height is fixed furniture, known to the planner like the table height; the board's
    # extent and everything else it reads come from the points.
    goal = {"type": GOAL_TYPE, "support": "shelf", "shelf_height": shelf.board_top}
    return Scene(env_id, objects, goal, meta)
