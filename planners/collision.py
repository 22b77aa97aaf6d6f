"""Voxel-overlap collision cost, vectorised.

Semantics (the same as SPOT's original implementation, its ``spot/collision.py``):

- A grid of 1.25 cm voxels (SPOT's 32³ over a 0.4 m cube, widened in xy; `CollisionConfig`).
  The default box spans x, y ∈ centre ± 0.2 m and z ∈ [table_z − 0.125, table_z + 0.275]: SPOT's
  grid (z ∈ [0.5, 0.9] with its table top at 0.625) shifted to our table height, so that
  sweep lengths and hence ratio magnitudes (which the ×10 weight was tuned for) match SPOT's.
- Only movable objects count; the table and shelf are never obstacles. Action = the moved object's
  points, anchor = the points of all *other* movable objects.
- Upward sweep: the action points are replicated at z offsets 0, v, 2v, ... (v = voxel edge),
  n = ceil((z_upper − max z of the action) / v) + 1 copies (z_upper = grid top), approximating the
  vertical corridor the object travels through when lifted or lowered.
- Ratio = (number of swept copies that fall into a voxel occupied by the anchor) / (total number of
  swept copies, including those outside the grid): a point fraction, not a voxel fraction.
- Pick = ratio at the object's current pose, drop = ratio at its new pose; edge cost = pick + drop.

Implementation: a copy j of a point lands in voxel row ``iz0 + j`` of the point's column, so the hit
count of a point is a range sum over that column of the anchor's occupancy, read from a cumulative
sum along z. This replaces SPOT's replicated clouds and ``np.add.at`` by O(points) lookups
(identical up to floating-point rounding at voxel boundaries).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spot_maniskill import se3
from spot_maniskill.cloud import SegmentedCloud


@dataclass(frozen=True)
class CollisionConfig:
    """Voxel grid of the collision cost. SPOT's original implementation uses 32³ voxels of 1.25 cm over a 0.4 m cube. We
    keep the voxel and the height (which sets the sweep length, hence the ratio's scale) and widen the
    grid in xy to our tasks' workspace: 40 × 40 × 32 voxels over 0.5 × 0.5 × 0.4 m centred at
    (-0.05, 0) in xy, from 12.5 cm below the table top to 27.5 cm above it."""

    voxel_size: float = 0.0125
    size_xy: float = 0.5
    height: float = 0.4
    centre_xy: tuple[float, float] = (-0.05, 0.0)
    table_z: float = 0.0
    below_table: float = 0.125
    """How far the grid reaches below the table top (SPOT's original implementation: 0.625 − 0.5)."""
    lift: float = 0.0
    """Raise the action points by this much before sweeping (0 = SPOT's original semantics). Objects resting on each other
    share a voxel layer, so a block merely sitting on another costs ~0.02 pick/drop and A* wades through
    table moves first (4-step block stacking, geometric oracle: 1,753 generated nodes with 0 vs 448 with
    one voxel); but one voxel also cuts the cost of shallow overlapping drops below what keeps plans
    collision-free (a synthetic 4-step problem is then "solved" in 2 colliding steps), so the default is 0."""

    max_overhang: float | None = None
    """Top-down placement feasibility (m): a placement is dropped, not just costed, when its box reaches more
    than this far, in both x and y, under the box of another object whose bottom is ``overhang_gap`` above
    its own, i.e. it would be lowered into or under that object (a plate slid under the rim of a plate
    lying on a bowl tips it over), or when it would come down over a smaller object standing on its host
    (`lowered_over`: a bowl seen only from outside, its inside hidden under a lid, shows no points a cup
    inside it would hit). Boxes, not voxels: a lifted dish shows few points on its underside.
    None: off (SPOT's original implementation has only the soft ratio)."""
    overhang_gap: float = 0.01
    """Objects whose bottom is less than this above the placed object's bottom stand beside it, not over it."""
    accepts: frozenset[tuple[str, str]] | None = None
    """Class feasibility: (host class, placed class) pairs. A placement that would rest on or in an object
    (`rests_on`) of a pair not listed is dropped (table bussing's ``class_rules`` prior, `tasks.table_bussing.rules.ACCEPTS`: a cup carries
    nothing). A task rule on class names, which the planner sees; None: off."""
    support_tolerance: float | None = None
    """Centred support (m): a placement that rests on or in an object (`rests_on`) is dropped when its
    footprint centre lies more than max(r_host − r_placed, 0) + this from the host's, r being half the
    mean xy width of each object's box as first seen (`off_centre`). The host is then `disc_host`, for
    the class rule too: objects are taken as round, their footprints as discs. For dishes: a cup
    whose centre is over a plate's box but whose foot reaches the plate's lip rests tilted on the rim, and
    a plate or bowl off a lower one's axis leans on one side of its rim. None: off."""

    @property
    def voxel(self) -> float:
        return self.voxel_size

    @property
    def shape(self) -> tuple[int, int, int]:
        n_xy = int(round(self.size_xy / self.voxel_size))
        return n_xy, n_xy, int(round(self.height / self.voxel_size))

    @property
    def lower(self) -> np.ndarray:
        cx, cy = self.centre_xy
        return np.array([cx - self.size_xy / 2, cy - self.size_xy / 2, self.table_z - self.below_table])

    @property
    def z_upper(self) -> float:
        return float(self.lower[2] + self.height)


class VoxelCollision:
    """Pick/drop collision ratios on a fixed grid; `anchor_grid` is built once per (node, object)."""

    def action_ratios(self, cloud: SegmentedCloud, object_id: int, T: np.ndarray) -> tuple[float, float]:
        """(pick, drop) ratios of moving ``object_id`` by world-frame ``T`` in ``cloud`` (e.g. to check a
        plan step independently of the planner's weights)."""
        movable = cloud.object_ids >= 0
        obj = cloud.points[cloud.object_ids == object_id]
        grid = self.anchor_grid(cloud.points[movable & (cloud.object_ids != object_id)])
        return float(self.ratio(obj, grid)), float(self.ratio(se3.apply(np.asarray(T), obj), grid))

    def __init__(self, config: CollisionConfig | None = None) -> None:
        self.config = config or CollisionConfig()
        self._lower = self.config.lower
        self._voxel = self.config.voxel
        self._shape = self.config.shape

    def voxel_index(self, points: np.ndarray) -> np.ndarray:
        """Integer voxel coordinates (..., 3) of points (..., 3) (may be outside [0, G))."""
        return np.floor((np.asarray(points, dtype=np.float64) - self._lower) / self._voxel).astype(np.int64)

    def occupancy(self, points: np.ndarray) -> np.ndarray:
        """Boolean occupancy (X, Y, Z) of points (N, 3); points outside the grid are dropped."""
        occ = np.zeros(self._shape, dtype=bool)
        if len(points):
            idx = self.voxel_index(points)
            ok = np.all((idx >= 0) & (idx < np.array(self._shape)), axis=1)
            idx = idx[ok]
            occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
        return occ

    def anchor_grid(self, anchor_points: np.ndarray) -> np.ndarray:
        """Cumulative anchor occupancy along z, (X, Y, Z + 1) int32, for `ratio`."""
        occ = self.occupancy(anchor_points)
        X, Y, Z = self._shape
        cum = np.zeros((X, Y, Z + 1), dtype=np.int32)
        np.cumsum(occ, axis=2, out=cum[:, :, 1:])
        return cum

    def ratio(self, action_points: np.ndarray, anchor_cum: np.ndarray) -> np.ndarray:
        """Swept-point collision ratio of action clouds (..., P, 3) against one anchor: shape (...)."""
        pts = np.asarray(action_points)
        batch = pts.shape[:-2]
        pts = pts.reshape(-1, pts.shape[-2], 3)
        P = pts.shape[1]
        if self.config.lift:
            pts = pts + np.array([0.0, 0.0, self.config.lift], dtype=pts.dtype)
        if P == 0:
            return np.zeros(batch)
        X, Y, Z = self._shape
        n = np.ceil((self.config.z_upper - pts[..., 2].max(axis=1)) / self._voxel).astype(np.int64) + 1
        n = np.maximum(n, 1)  # (B,)
        idx = self.voxel_index(pts)  # (B, P, 3)
        ix, iy, iz = idx[..., 0], idx[..., 1], idx[..., 2]
        inside = (ix >= 0) & (ix < X) & (iy >= 0) & (iy < Y)
        ixc, iyc = np.clip(ix, 0, X - 1), np.clip(iy, 0, Y - 1)
        lo = np.clip(iz, 0, Z)
        hi = np.clip(iz + n[:, None], 0, Z)
        hits = anchor_cum[ixc, iyc, hi] - anchor_cum[ixc, iyc, lo]
        hits = np.where(inside & (hi > lo), hits, 0).sum(axis=1)
        return (hits / (P * n)).reshape(batch)


def rests_on(boxes: np.ndarray, j: int, gap: float = 0.02) -> np.ndarray:
    """(B,) column of the object that object ``j`` rests on or in, per arrangement of boxes (B, M, 2, 3), or
    -1 (table, shelf, mid-air): of the boxes whose xy contains ``j``'s box centre, whose bottom is not above
    ``j``'s and whose top lies between ``j``'s bottom − ``gap`` and ``j``'s top (stacked on it, or nested in
    it: a bowl in a bowl rests on the lower one's rim, below its top), the one with the highest top."""
    placed = boxes[:, j : j + 1]  # (B, 1, 2, 3)
    c = 0.5 * (placed[:, :, 0, :2] + placed[:, :, 1, :2])
    inside = ((c >= boxes[:, :, 0, :2]) & (c <= boxes[:, :, 1, :2])).all(-1)
    return _highest_support(boxes, j, gap, inside)


def _highest_support(boxes: np.ndarray, j: int, gap: float, footprint: np.ndarray) -> np.ndarray:
    """(B,) of the objects flagged in ``footprint`` (B, M) whose bottom is not above ``j``'s and whose top
    lies between ``j``'s bottom − ``gap`` and ``j``'s top, the column with the highest top, or -1."""
    placed = boxes[:, j : j + 1]
    top = boxes[:, :, 1, 2]
    under = (
        (boxes[:, :, 0, 2] <= placed[:, :, 0, 2])
        & (top > placed[:, :, 0, 2] - gap)
        & (top < placed[:, :, 1, 2])
    )
    host = footprint & under
    host[:, j] = False
    best = np.where(host, top, -np.inf).argmax(-1)
    return np.where(host.any(-1), best, -1)


def lowered_under(boxes: np.ndarray, j: int, depth: float, gap: float) -> np.ndarray:
    """(B,) whether object ``j``'s box in each candidate arrangement (B, M, 2, 3) reaches more than
    ``depth`` in x and y under the box of another object whose bottom is more than ``gap`` above its own
    (`CollisionConfig.max_overhang`)."""
    placed = boxes[:, j : j + 1]  # (B, 1, 2, 3)
    overlap = np.minimum(placed[:, :, 1, :2], boxes[:, :, 1, :2]) - np.maximum(
        placed[:, :, 0, :2], boxes[:, :, 0, :2]
    )
    above = boxes[:, :, 0, 2] > placed[:, :, 0, 2] + gap  # (B, M)
    hit = (overlap > depth).all(-1) & above
    hit[:, j] = False
    return hit.any(-1)


def lowered_over(boxes: np.ndarray, j: int, gap: float, host: np.ndarray) -> np.ndarray:
    """(B,) whether object ``j``'s box in each candidate arrangement (B, M, 2, 3), resting on column
    ``host[b]`` (-1: the table), comes down over another object: a smaller one, its footprint box inside
    ``j``'s (within ``gap``), standing on that host (its bottom above the host's) or on the table, at
    ``j``'s level (its bottom less than ``gap`` above ``j``'s) and with its top more than ``gap`` above
    ``j``'s bottom, so that it would end up inside ``j`` (a bowl lowered around a cup). What a nested
    object goes into is wider than it, or lies at or below its host's bottom."""
    placed = boxes[:, j : j + 1]  # (B, 1, 2, 3)
    rows = np.arange(len(boxes))
    inside = (
        (boxes[:, :, 0, :2] > placed[:, :, 0, :2] - gap) & (boxes[:, :, 1, :2] < placed[:, :, 1, :2] + gap)
    ).all(-1)
    on = host >= 0
    bottom, other_bottom = placed[:, :, 0, 2], boxes[:, :, 0, 2]
    base = np.where(on, boxes[rows, np.maximum(host, 0), 0, 2], -np.inf)[:, None]
    level = (other_bottom > base) & (other_bottom < bottom + gap) & (boxes[:, :, 1, 2] > bottom + gap)
    hit = inside & level
    hit[:, j] = False
    hit[rows[on], host[on]] = False
    return hit.any(-1)


def disc_host(
    boxes: np.ndarray, radii: np.ndarray, j: int, gap: float = 0.02, margin: float = 0.003
) -> np.ndarray:
    """(B,) column of the object that object ``j`` rests on or in, for round objects of footprint ``radii``
    (M,): as `rests_on`, but a candidate needs only a footprint disc overlapping ``j``'s by more than
    ``margin``, not ``j``'s centre over its box, so a bowl whose edge lands on a cup's rim has the cup as
    its host instead of nothing (mid-air)."""
    c = 0.5 * (boxes[:, :, 0, :2] + boxes[:, :, 1, :2])  # (B, M, 2)
    overlap = np.linalg.norm(c - c[:, j : j + 1], axis=-1) < radii[j] + radii - margin
    return _highest_support(boxes, j, gap, overlap)


def off_centre(boxes: np.ndarray, radii: np.ndarray, j: int, host: np.ndarray, tol: float) -> np.ndarray:
    """(B,) whether object ``j``, resting on column ``host[b]`` (-1: on nothing) of each arrangement of boxes
    (B, M, 2, 3), has its box centre more than max(radii[host] − radii[j], 0) + ``tol`` from the host's in
    xy: not fully on the host's footprint (smaller objects) or not on its axis (wider ones)
    (`CollisionConfig.support_tolerance`)."""
    on = host >= 0
    h = np.where(on, host, 0)
    rows = np.arange(len(boxes))
    c = 0.5 * (boxes[:, :, 0, :2] + boxes[:, :, 1, :2])  # (B, M, 2)
    d = np.linalg.norm(c[:, j] - c[rows, h], axis=-1)
    return on & (d > np.maximum(radii[h] - radii[j], 0.0) + tol)
