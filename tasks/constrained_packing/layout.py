"""Footprints of constrained packing's blocks at given poses, and the rules judged on them without a
simulator: Points2Plans' "placement blocked by an already-placed block" (`placements_blocked`) and SPOT's
"already-placed blocks undisturbed" (`disturbed_objects`)."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np

from spot_maniskill import se3
from spot_maniskill.scene import Scene, SceneObject
from spot_maniskill.tasks.base import boxes_overlap
from spot_maniskill.tasks.constrained_packing.shelf import ShelfConfig


def grasp_side(size: Sequence[float]) -> float:
    """The shorter horizontal extent: what the fingers close on."""
    return float(min(size[0], size[1]))


def flat_box(o: SceneObject, tall: float = 10.0) -> SceneObject:
    """The object's footprint as a tall box at z = 0 (reduces the 3-D SAT test to 2-D)."""
    yaw = float(se3.yaw_of(se3.pose_to_matrix(np.array(o.pose))))
    return SceneObject(
        o.id, o.cls, (o.size[0], o.size[1], tall), (o.pose[0], o.pose[1], 0.0, *se3.yaw_quat(yaw))
    )


def footprint_aabb(o: SceneObject) -> tuple[np.ndarray, np.ndarray]:
    """xy min and max (2,), (2,) of the object's box corners at its pose."""
    T = se3.pose_to_matrix(np.array(o.pose))
    signs = np.array(list(itertools.product((-0.5, 0.5), repeat=3)))
    corners = se3.apply(T, signs * np.array(o.size))
    return corners[:, :2].min(axis=0), corners[:, :2].max(axis=0)


def placements_blocked(
    placed: Sequence[SceneObject], shelf: ShelfConfig, approach: str = "front", slack: float = 0.002
) -> list[bool]:
    """Points2Plans' feasibility rule: is placement k blocked by a block placed before it?

    ``placed`` lists the shelved blocks in placement order, each at its final pose. With
    ``approach="front"`` (P2P's cupboard: objects enter from the open front, -x) placement k is blocked when
    an earlier block intersects the corridor its footprint sweeps from the board's front edge to its final
    pose; this forces back-to-front ordering. With ``approach="top"`` (this task's roofless shelf, reached
    top-down) only an earlier block overlapping the final footprint blocks it. ``slack`` (m) ignores
    touching contact.
    """
    if approach not in ("front", "top"):
        raise ValueError(f"approach must be 'front' or 'top', got {approach!r}")
    out = []
    for k, o in enumerate(placed):
        if approach == "front":
            lo, hi = footprint_aabb(o)
            x0 = min(float(shelf.board_min_xy[0]), float(lo[0])) - slack
            c = (0.5 * (x0 + hi[0]), 0.5 * (lo[1] + hi[1]), 0.0, 1.0, 0.0, 0.0, 0.0)
            sweep = SceneObject(-1, "corridor", (float(hi[0] - x0), float(hi[1] - lo[1]), 10.0), c)
        else:
            sweep = flat_box(o)
        out.append(any(boxes_overlap(sweep, flat_box(e), slack=slack) for e in placed[:k]))
    return out


def disturbed_objects(before: Scene, after: Scene, moved: int, tolerance: float = 0.01) -> list[int]:
    """Ids of objects other than ``moved`` whose position changed by more than ``tolerance`` (m) between
    two scenes (e.g. `current_scene()` before and after one pick-and-place): SPOT's "undisturbed" rule."""
    pos_b = {o.id: np.array(o.pose[:3]) for o in before.objects}
    return [
        o.id
        for o in after.objects
        if o.id != moved and o.id in pos_b and np.linalg.norm(np.array(o.pose[:3]) - pos_b[o.id]) > tolerance
    ]
