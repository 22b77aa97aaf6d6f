"""Shape estimates from partial object points: the yaw of symmetric footprints and oriented boxes.

A camera sees at most the top and the faces turned towards it, so an axis-aligned box of the visible
points of a yawed block is biased towards the cameras (measured: 1.6 cm for a 40°-yawed cube under
another one). Each visible side face spans the object's full extent along its own horizontal axis, so a
box aligned with the object's yaw is complete once one face of each orientation (or the top) is seen.
A revolved object (a dish) is boxed from the circle through its rim instead: occlusion by a cup in it or a
neighbour clips the box of its points (measured on the 16 bussing scenes: bowl box centres off by 8.5 mm
on average and up to 42 mm, rim-circle centres by at most 3.2 mm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spot_maniskill import se3
from spot_maniskill.symmetry import symmetry_order


def angular_harmonic(points: np.ndarray, order: int, centre: str = "mean", weight: str = "r2"):
    """The ``order``-th angular harmonic of a point set's xy, sum_i w_i exp(i * order * phi_i), as its
    (real, imaginary) parts (numpy scalars of the points' precision): phi_i, r_i are the points' polar
    coordinates about their centroid (``centre="mean"``) or the midpoint of their xy bounds (``"box"``);
    the weights are w_i = r_i^2 (``weight="r2"``: outline corners dominate) or r_i^order
    (``"r^order"``, summed as (x + iy)^order without trigonometry)."""
    xy = points[:, :2]
    if centre == "mean":
        xy = xy - xy.mean(0)
    elif centre == "box":
        xy = xy - 0.5 * (xy.min(axis=0) + xy.max(axis=0))
    else:
        raise ValueError(f"centre must be 'mean' or 'box', got {centre!r}")
    if weight == "r^order":
        m = np.sum((xy[:, 0] + 1j * xy[:, 1]) ** order)
        return m.real, m.imag
    if weight != "r2":
        raise ValueError(f"weight must be 'r2' or 'r^order', got {weight!r}")
    phi = np.arctan2(xy[:, 1], xy[:, 0])
    r2 = (xy**2).sum(1)
    return (r2 * np.cos(order * phi)).sum(), (r2 * np.sin(order * phi)).sum()


def symmetric_yaw(points: np.ndarray, order: int, centre: str = "mean", weight: str = "r2") -> float:
    """Orientation (mod 2*pi/order, in [-pi/order, pi/order]) of a point set with ``order``-fold symmetry
    about z: the angle of its `angular_harmonic` over ``order``. For a square outline it points at a
    corner, i.e. the edges lie at +-45 deg from it (`footprint_yaw` gives the edges). The yaw snap compares
    it between two objects (`learning.refinement.snap_yaw`); `learning.ops.symmetric_yaw` is its batched
    torch twin (centred points, r^2 weights) for training."""
    c, s = angular_harmonic(points, order, centre, weight)
    return float(np.arctan2(s, c) / order)


def footprint_yaw(points: np.ndarray) -> float:
    """Yaw (mod 90°, in [-45°, 45°)) of a box footprint's edges: the 4-fold `angular_harmonic` about the
    xy bounds' midpoint with r^4 weights, turned from the corners to the edges (0 when it vanishes); works
    for a filled top face as well as for the L- or U-shaped traces of side faces."""
    c, s = angular_harmonic(points, 4, centre="box", weight="r^order")
    if np.hypot(c, s) < 1e-12:
        return 0.0
    return float(se3.wrap_angle(np.arctan2(s, c) - np.pi) / 4.0)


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


def fit_circle(xy: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic (Kasa) least-squares circle: (centre (2,), radius)."""
    xy = np.asarray(xy, dtype=np.float64)
    A = np.column_stack([2 * xy, np.ones(len(xy))])
    b = (xy**2).sum(1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    centre = sol[:2]
    return centre, float(np.sqrt(max(sol[2] + centre @ centre, 0.0)))


RIM_BAND = 0.012
"""Points within this (m) of a revolved object's top are its rim (the circle fit of `oriented_box`)."""


def rim_points(points: np.ndarray, band: float = RIM_BAND) -> tuple[float, np.ndarray]:
    """(top, rim points): the top of an object's points (99.5th height percentile, robust to stray
    points) and the points within ``band`` of it."""
    top = float(np.percentile(points[:, 2], 99.5))
    return top, points[points[:, 2] > top - band]


def rim_circle(
    points: np.ndarray, band: float = RIM_BAND, max_residual: float = 0.004
) -> tuple[np.ndarray, float] | None:
    """Centre (2,) and radius of the circle through the top band of an upright revolved object's points,
    or None when the fit is implausible: fewer than 10 rim points, rim points off the circle by more
    than ``max_residual`` (RMS), or a radius that does not match the points' extent (a fallen dish).
    Half a rim is enough (a bowl under a plate, seen only by the low camera)."""
    points = np.asarray(points, dtype=np.float64)
    _, rim = rim_points(points, band)
    if len(rim) < 10:
        return None
    centre, r = fit_circle(rim[:, :2])
    half = 0.5 * float(np.max(points[:, :2].max(axis=0) - points[:, :2].min(axis=0)))
    residual = np.sqrt(np.mean((np.linalg.norm(rim[:, :2] - centre, axis=1) - r) ** 2))
    if not (0.8 * half <= r <= 1.5 * half) or residual > max_residual:
        return None
    return centre, r


def oriented_box(points: np.ndarray, revolved: bool = False) -> OrientedBox:
    """Yaw-aligned bounding box of an object's points (yaw from `footprint_yaw`). A ``revolved`` object
    such as a dish gets yaw 0 (its 4-fold moment is noise, and a partial rim ring boxed at 45 deg comes out
    sqrt(2) too wide) and, when `rim_circle` fits, the xy square circumscribing its rim circle."""
    points = np.asarray(points, dtype=np.float64)
    yaw = 0.0 if revolved else footprint_yaw(points)
    local = points @ se3.rot_z(yaw)  # rows: R^T p
    lo, hi = local.min(axis=0), local.max(axis=0)
    centre = se3.rot_z(yaw) @ ((lo + hi) / 2)
    extents = hi - lo
    circle = rim_circle(points) if revolved else None
    if circle is not None:
        centre[:2], extents[:2] = circle[0], 2 * circle[1]
    return OrientedBox(centre, yaw, extents)


def object_corners(cloud, ids: list[int]) -> np.ndarray:
    """(M, 8, 3) oriented-box corners of each object in ``ids`` (a `SegmentedCloud`); raises `CloudError`
    naming any object without points."""
    cloud.object_bounds(ids)
    return np.stack(
        [
            oriented_box(cloud.object_points(i), symmetry_order(cloud.classes.get(i, "")) == 0).corners()
            for i in ids
        ]
    )


def corner_bounds(corners: np.ndarray) -> np.ndarray:
    """Axis-aligned bounds (..., 2, 3) of corner sets (..., 8, 3)."""
    return np.stack([corners.min(axis=-2), corners.max(axis=-2)], axis=-2)


def object_boxes(cloud, ids: list[int]) -> np.ndarray:
    """(M, 2, 3) axis-aligned bounds of the objects' oriented boxes: what the task heuristics read."""
    return corner_bounds(object_corners(cloud, ids))


def revolved_rest_shift(
    moved: np.ndarray, support: np.ndarray, axis_xy: np.ndarray, gap: float = 0.002
) -> float | None:
    """Vertical shift (m) that rests a revolved object (a dish: its ``moved`` points, upright, on the
    vertical axis through ``axis_xy``) on the ``support`` points beneath it. The object is taken as the
    solid its points sweep about the axis, filled inwards: at radius r its lowest material is the lowest
    point at radius >= r. Every support point at radius r and height z then bounds the shift from
    below by z minus that height, plus ``gap``. Unlike `drop_to_contact`, which compares points a few mm
    apart horizontally, a steep wall is not stopped by a rim beside it: a 6 mm neighbourhood on a cup's
    5:1 flare rests a cup on a cup 3 cm too high (this: 8 mm on the development scenes, since each mm of
    axis error is 5 mm of height there). None when no support point lies within the object's
    radius."""
    moved, support = np.asarray(moved, dtype=np.float64), np.asarray(support, dtype=np.float64)
    if len(moved) == 0 or len(support) == 0:
        return None
    axis_xy = np.asarray(axis_xy, dtype=np.float64)
    r_moved = np.linalg.norm(moved[:, :2] - axis_xy, axis=1)
    order = np.argsort(r_moved)
    r_sorted = r_moved[order]
    lowest_beyond = np.minimum.accumulate(moved[order, 2][::-1])[::-1]  # min z over points at radius >= r_i
    r_support = np.linalg.norm(support[:, :2] - axis_xy, axis=1)
    under = r_support <= r_sorted[-1]
    if not under.any():
        return None
    idx = np.searchsorted(r_sorted, r_support[under])
    return float(np.max(support[under, 2] - lowest_beyond[idx])) + gap


def drop_to_contact(
    moved: np.ndarray, support: np.ndarray, radius: float = 0.006, gap: float = 0.002
) -> float | None:
    """Vertical shift (m) that rests the ``moved`` points on the ``support`` points beneath them: the
    largest (support z - moved z) over points about ``radius`` or closer horizontally (same or
    neighbouring cell of a grid of radius / 2), plus ``gap``. Points see only what the cameras saw, so a
    cup dropped into a bowl meets the bowl's visible inner wall, which is how it nests. None when no
    support point lies under the moved footprint. Gridded (lowest moved / highest support point per
    cell): ~1 ms for a dish."""
    moved, support = np.asarray(moved, dtype=np.float64), np.asarray(support, dtype=np.float64)
    if len(moved) == 0 or len(support) == 0:
        return None
    cell = 0.5 * radius  # a 3 x 3 neighbourhood then reaches 0.5-1.4 radius
    lo = moved[:, :2].min(0) - 2 * cell
    shape = tuple(np.floor((moved[:, :2].max(0) + 2 * cell - lo) / cell).astype(int) + 1)
    cells = np.floor((support[:, :2] - lo) / cell).astype(int)
    inside = np.all((cells >= 0) & (cells < shape), axis=1)
    if not inside.any():
        return None
    top = np.full(shape, -np.inf)
    np.maximum.at(top, tuple(cells[inside].T), support[inside, 2])
    near = top.copy()  # highest support point in each cell's 3 x 3 neighbourhood
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            shifted = np.full(shape, -np.inf)
            shifted[max(dx, 0) : shape[0] + min(dx, 0), max(dy, 0) : shape[1] + min(dy, 0)] = top[
                max(-dx, 0) : shape[0] + min(-dx, 0), max(-dy, 0) : shape[1] + min(-dy, 0)
            ]
            near = np.maximum(near, shifted)
    mc = np.floor((moved[:, :2] - lo) / cell).astype(int)
    lift = near[mc[:, 0], mc[:, 1]] - moved[:, 2]
    best = float(lift.max())
    return None if not np.isfinite(best) else best + gap
