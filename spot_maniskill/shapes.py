"""Shape estimates from partial object points: footprint yaw and oriented boxes.

A camera sees at most the top and the faces turned towards it, so an axis-aligned box of the visible
points of a yawed block is biased towards the cameras (measured: 1.6 cm for a 40°-yawed cube under
another one). Each visible side face spans the object's full extent along its own horizontal axis, so a
box aligned with the object's yaw is complete once one face of each orientation (or the top) is seen.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spot_maniskill import se3


def footprint_yaw(points: np.ndarray) -> float:
    """Yaw (mod 90°, in [-45°, 45°)) of a box footprint from the 4-fold moment of its xy points; works
    for a filled top face as well as for the L- or U-shaped traces of side faces."""
    xy = points[:, :2] - 0.5 * (points[:, :2].min(axis=0) + points[:, :2].max(axis=0))
    m = np.sum((xy[:, 0] + 1j * xy[:, 1]) ** 4)
    if abs(m) < 1e-12:
        return 0.0
    return float(se3.wrap_angle(np.angle(m) - np.pi) / 4.0)


@dataclass(frozen=True)
class OrientedBox:
    centre: np.ndarray  # (3,)
    yaw: float
    extents: np.ndarray  # (3,) full side lengths along (yaw, yaw + 90°, z)

    def corners(self) -> np.ndarray:
        """The 8 corners (8, 3) in the world frame."""
        signs = np.array(
            [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64
        )
        local = signs * (self.extents / 2)
        return local @ se3.rot_z(self.yaw).T + self.centre


def oriented_box(points: np.ndarray) -> OrientedBox:
    """Yaw-aligned bounding box of an object's points (yaw from `footprint_yaw`)."""
    points = np.asarray(points, dtype=np.float64)
    yaw = footprint_yaw(points)
    local = points @ se3.rot_z(yaw)  # rows: R^T p
    lo, hi = local.min(axis=0), local.max(axis=0)
    centre = se3.rot_z(yaw) @ ((lo + hi) / 2)
    return OrientedBox(centre, yaw, hi - lo)


def object_corners(cloud, ids: list[int]) -> np.ndarray:
    """(M, 8, 3) oriented-box corners of each object in ``ids`` (a `SegmentedCloud`); raises `CloudError`
    naming any object without points."""
    cloud.object_bounds(ids)
    return np.stack([oriented_box(cloud.object_points(i)).corners() for i in ids])


def corner_bounds(corners: np.ndarray) -> np.ndarray:
    """Axis-aligned bounds (..., 2, 3) of corner sets (..., 8, 3)."""
    return np.stack([corners.min(axis=-2), corners.max(axis=-2)], axis=-2)


def object_boxes(cloud, ids: list[int]) -> np.ndarray:
    """(M, 2, 3) axis-aligned bounds of the objects' oriented boxes: what the task heuristics read."""
    return corner_bounds(object_corners(cloud, ids))


def drop_to_contact(
    moved: np.ndarray, support: np.ndarray, radius: float = 0.006, gap: float = 0.002
) -> float | None:
    """Vertical shift (m) that rests the ``moved`` points on the ``support`` points beneath them: the
    largest (support z - moved z) over pairs closer than ``radius`` horizontally, plus ``gap``. Points see
    only what the cameras saw, so a cup dropped into a bowl meets the bowl's visible inner wall, which is
    how it nests. None when no support point lies under the moved footprint."""
    moved, support = np.asarray(moved, dtype=np.float64), np.asarray(support, dtype=np.float64)
    if len(moved) == 0 or len(support) == 0:
        return None
    lo, hi = moved[:, :2].min(0) - radius, moved[:, :2].max(0) + radius
    support = support[np.all((support[:, :2] >= lo) & (support[:, :2] <= hi), axis=1)]
    best = -np.inf
    for chunk in np.array_split(moved, max(1, len(moved) * len(support) // 2_000_000 + 1)):
        d2 = ((chunk[:, None, :2] - support[None, :, :2]) ** 2).sum(-1)
        lift = np.where(d2 < radius * radius, support[None, :, 2] - chunk[:, None, 2], -np.inf)
        if lift.size:
            best = max(best, float(lift.max()))
    return None if not np.isfinite(best) else best + gap
