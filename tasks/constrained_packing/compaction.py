"""Shelf compaction (the ``shelf_compaction`` prior): a block placement over the shelf board is turned to
the board axes (grasp side along x), rested on the board and slid towards the back wall and a side wall
until it touches a wall or a shelved block, keeping the fingers' clearance (`compact_on_board`, which
places the footprint with the board packer `packing.board_spot`). The board's free rectangle comes from
the shelf points (`estimate_free_board`) and the blocks' boxes from their points: everything here reads
points only. Proposals that compact to the same pose are merged (their p summed). `ShelfPacker` gives
the geometric oracle the same placements.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spot_maniskill import se3
from spot_maniskill.cloud import SHELF_ID, CloudError, SegmentedCloud
from spot_maniskill.learning.refinement import merge_duplicates
from spot_maniskill.shapes import corner_bounds, object_corners, oriented_box
from spot_maniskill.surfaces import SurfaceMemory, estimate_support_surface
from spot_maniskill.tasks.constrained_packing.config import BoardGaps
from spot_maniskill.tasks.constrained_packing.packing import FreeBoard, board_spot


@dataclass(frozen=True)
class ShelfCompaction(BoardGaps):
    """How `compact_on_board` packs a block onto the shelf board (metres).

    The gaps (`BoardGaps`) are those of the env's layout (`PackingLayoutConfig`), except that a footprint
    may overhang the open front edge by ``edge_tolerance`` (the planner's goal allows 5 mm, the env
    10 mm) and that, when no spot keeps the gaps (the points overestimate sizes by 0.5-2.5 mm and the
    sizes are drawn with ~6 mm to spare), they are scaled by the next of ``gap_scales``.
    """

    gap_scales: tuple[float, ...] = (1.0, 0.75, 0.5)
    yaw: str = "grasp_x"
    """"grasp_x": the shorter side along world x (as `packing.pack_rows`); "nearest": the board axis
    nearest the proposal's yaw."""
    capture_margin: float = 0.03
    """A proposal counts as a shelf placement when its footprint centre lies within this of the free
    board rectangle and its bottom no lower than ``below_window`` under the board top."""
    below_window: float = 0.03
    wall_height: float = 0.005
    """Shelf points this far above the board top are walls."""
    min_wall_points: int = 5
    merge: bool = True
    """Merge proposals that compact to the same pose, summing their probabilities."""
    fallback: bool = False
    """Off by default (it is a geometric proposal, not a refinement of a learned one): when none of a
    block's k proposals lands on the board, add its `board_placement` (side nearer its current
    position) with mass 1 / (k + 1)."""


def estimate_free_board(points: np.ndarray, z: float | None = None, cfg: ShelfCompaction | None = None):
    """The free board rectangle from a shelf's points (SHELF_ID): the board top is
    `estimate_support_surface`'s height (or ``z``); shelf points ``cfg.wall_height`` above it are walls.
    Each side's bound is the inner face (nearest point) of the wall points in a central band on that
    side, or, if there are none, the board layer's 1st/99th percentile (an open edge). The back is the
    walled x side opposite an open one (+x when both or neither are walled). None without points."""

    cfg = cfg or ShelfCompaction()
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) == 0:
        return None
    if z is None:
        z = estimate_support_surface(pts).z
    layer = pts[np.abs(pts[:, 2] - z) < 0.004]
    if len(layer) == 0:
        return None
    lo, hi = np.percentile(layer[:, :2], 1, axis=0), np.percentile(layer[:, :2], 99, axis=0)
    c, r = 0.5 * (lo + hi), 0.5 * (hi - lo)
    walls = pts[pts[:, 2] > z + cfg.wall_height]
    bounds, present = [], []
    for axis, sign in ((0, -1), (0, 1), (1, -1), (1, 1)):
        other = 1 - axis
        band = walls[
            (np.abs(walls[:, other] - c[other]) < 0.5 * r[other]) & (sign * (walls[:, axis] - c[axis]) > 0)
        ]
        if len(band) >= cfg.min_wall_points:
            bounds.append(float(band[:, axis].max() if sign < 0 else band[:, axis].min()))
            present.append(True)
        else:
            bounds.append(float(lo[axis] if sign < 0 else hi[axis]))
            present.append(False)
    back = -1 if present[0] and not present[1] else 1
    return FreeBoard(
        float(z), np.array([bounds[0], bounds[2]]), np.array([bounds[1], bounds[3]]), tuple(present), back
    )


def _board_occupants(corners: dict[int, np.ndarray], oid: int, board: FreeBoard, height: float) -> np.ndarray:
    """(n, 2, 2) xy bounds of the other objects' boxes in the layer the block would occupy on the board."""
    out = []
    lo, hi = board.xy_min - 0.05, board.xy_max + 0.05
    for q, qc in corners.items():
        if q == oid:
            continue
        bq = corner_bounds(qc)
        cxy = bq[:, :2].mean(0)
        if bq[1, 2] > board.z + 0.002 and bq[0, 2] < board.z + height and np.all((cxy >= lo) & (cxy <= hi)):
            out.append(bq[:, :2])
    return np.array(out).reshape(-1, 2, 2)


def compact_on_board(
    Ts: np.ndarray,
    cloud: SegmentedCloud,
    oid: int,
    board: FreeBoard,
    cfg: ShelfCompaction,
    corners: dict[int, np.ndarray] | None = None,
    sides: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Compact the placements ``Ts`` (k, 4, 4) of block ``oid`` that land over the shelf board: turn it to
    the board axes (`ShelfCompaction.yaw`), rest its box bottom on the board top and move it to
    `board_spot` (towards the back wall, then a side wall: the one nearer the proposal, or on ``sides``
    (k,) of +-1, when both have room). Returns the new transforms and a (k,) mask of the compacted ones (unchanged: proposals
    elsewhere, or when the board has no room). ``corners``: oriented-box corners per movable id."""
    Ts = np.asarray(Ts, dtype=np.float64).reshape(-1, 4, 4)
    box = oriented_box(cloud.object_points(oid))
    placed = se3.apply(Ts, box.corners())  # (k, 8, 3)
    centre, bottom = placed[..., :2].mean(axis=1), placed[..., 2].min(axis=1)
    m = cfg.capture_margin
    on = np.all((centre >= board.xy_min - m) & (centre <= board.xy_max + m), axis=1)
    on &= bottom >= board.z - cfg.below_window
    out = Ts.copy()
    if not on.any():
        return out, on
    if corners is None:
        corners = dict(zip(cloud.movable_ids, object_corners(cloud, cloud.movable_ids)))
    occupied = _board_occupants(corners, oid, board, float(box.extents[2]))
    e0, e1 = float(box.extents[0]), float(box.extents[1])
    if cfg.yaw == "grasp_x":
        quarter = np.full(len(Ts), 0 if e0 <= e1 else 1)
    elif cfg.yaw == "nearest":
        quarter = np.round((box.yaw + se3.yaw_of(Ts)) / (0.5 * np.pi)).astype(int) % 2
    else:
        raise ValueError(f"ShelfCompaction.yaw must be 'grasp_x' or 'nearest', got {cfg.yaw!r}")
    if sides is None:
        sides = np.where(centre[:, 1] >= board.centre[1], 1, -1)
    cache: dict[tuple[int, int], np.ndarray | None] = {}
    compacted = np.zeros(len(Ts), dtype=bool)
    for i in np.flatnonzero(on):
        key = (int(quarter[i]), int(sides[i]))
        if key not in cache:
            size = np.array([e1, e0] if key[0] else [e0, e1])
            cache[key] = board_spot(size, occupied, board, cfg, key[1])
        spot = cache[key]
        if spot is None:
            continue
        # rotation (mod pi: a box is 2-fold symmetric) taking the box axis 0 to world angle quarter * 90 deg
        delta = float((0.5 * np.pi * key[0] - box.yaw + 0.5 * np.pi) % np.pi - 0.5 * np.pi)
        target = np.array([spot[0], spot[1], board.z + 0.5 * float(box.extents[2])])
        out[i] = se3.yaw_about(box.centre, delta, target - box.centre)
        compacted[i] = True
    return out, compacted


def board_placement(
    cloud: SegmentedCloud,
    oid: int,
    board: FreeBoard,
    cfg: ShelfCompaction,
    side: int,
    corners: dict[int, np.ndarray] | None = None,
) -> np.ndarray | None:
    """The compacted board placement (4, 4) of block ``oid`` towards side ``side`` (+-1), whatever its
    proposal, or None if the board has no room (`compact_on_board` from a proposal at the board centre)."""
    corner = oriented_box(cloud.object_points(oid)).corners()
    lo, hi = corner.min(axis=0), corner.max(axis=0)
    T0 = se3.make_transform(translation=np.r_[board.centre - 0.5 * (lo + hi)[:2], board.z - lo[2]])
    Ts, ok = compact_on_board(T0[None], cloud, oid, board, cfg, corners, np.array([side]))
    return Ts[0] if ok[0] else None


class _BoardCache:
    """The free board of the last shelf seen (the shelf never moves; planners call with node clouds). The
    board height is remembered from a view where the board was visible (`SurfaceMemory`)."""

    def __init__(self, cfg: ShelfCompaction):
        self.cfg, self._key, self._board = cfg, None, None
        self._surface = SurfaceMemory()

    def __call__(self, cloud: SegmentedCloud) -> FreeBoard | None:
        shelf = cloud.object_points(SHELF_ID)
        if len(shelf) == 0:
            return None
        key = hash((shelf.shape, np.ascontiguousarray(shelf).tobytes()))
        if key != self._key:
            try:
                self._board = estimate_free_board(shelf, z=self._surface(shelf).z, cfg=self.cfg)
            except CloudError:
                self._board = None
            self._key = key
        return self._board


class ShelfCompactionRefiner:
    """The ``shelf_compaction`` prior as a `learning.refinement.PlacementRefiner`: compacts the proposals
    of a block (symmetry order >= 2) that land over the board; merges those that end in the same pose."""

    def __init__(self, config: ShelfCompaction | None = None):
        self.config = config or ShelfCompaction()
        self._board = _BoardCache(self.config)

    def refine(self, cloud, object_id, order, transforms, probabilities, corners):
        board = self._board(cloud)
        if board is None or order < 2:
            return transforms, probabilities
        cfg, oid = self.config, int(object_id)
        Ts, p = transforms, probabilities
        Ts, moved = compact_on_board(Ts, cloud, oid, board, cfg, corners)
        if cfg.merge and moved.any():
            Ts, p = merge_duplicates(Ts, p)
        if cfg.fallback and not moved.any():
            y = cloud.object_points(oid)[:, 1].mean()
            T = board_placement(cloud, oid, board, cfg, 1 if y >= board.centre[1] else -1, corners)
            if T is not None:
                n = len(p)
                Ts, p = np.concatenate([Ts, T[None]]), np.r_[p * n / (n + 1), 1 / (n + 1)]
        return Ts, p


class ShelfPacker:
    """Packed board placements for the geometric oracle (`planners.oracles.ShelfPacker`)."""

    def __init__(self, config: ShelfCompaction | None = None):
        self.config = config or ShelfCompaction()
        self._board = _BoardCache(self.config)

    def free_board(self, cloud: SegmentedCloud, surface=None) -> FreeBoard | None:
        if surface is not None:
            return FreeBoard(surface.z, np.array(surface.xy_min), np.array(surface.xy_max), (False,) * 4, 1)
        return self._board(cloud)

    def placement(self, cloud, object_id, board, side, corners) -> np.ndarray | None:
        return board_placement(cloud, int(object_id), board, self.config, side, corners)
