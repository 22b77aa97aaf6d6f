"""Shelf compaction (the ``shelf_compaction`` prior): a block placement over the shelf board is turned to
the board axes (grasp side along x), rested on the board and slid towards the back wall and a side wall
until it touches a wall or a shelved block, keeping the fingers' clearance (`compact_on_board`). The
board's free rectangle comes from the shelf points (`estimate_free_board`); everything here reads points
only. Proposals that compact to the same pose are merged (their p summed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spot_maniskill import se3
from spot_maniskill.cloud import SHELF_ID, CloudError, SegmentedCloud
from spot_maniskill.learning.refinement import merge_duplicates
from spot_maniskill.shapes import corner_bounds, object_corners, oriented_box
from spot_maniskill.surfaces import estimate_support_surface


@dataclass(frozen=True)
class ShelfCompaction:
    """How `compact_on_board` packs a block onto the shelf board (metres).

    The gaps are those of the env's own packer (``tasks.constrained_packing.PackingLayoutConfig``): the
    block is turned so that its grasp side (the shorter one, closed on by the fingers) lies along x, so
    the 15 mm fingertips need ``finger_gap`` behind it (to the back wall or the block behind) and the
    sides only ``side_gap`` (to the side walls and the blocks beside it). When no spot has these gaps
    (the points overestimate sizes by 0.5-2.5 mm and the sizes are drawn with ~6 mm to spare), the gaps
    are scaled by the next of ``gap_scales``.
    """

    finger_gap: float = 0.02
    side_gap: float = 0.008
    edge_margin: float = 0.005
    """Distance kept from an open board edge (the front) when the block is pushed against it."""
    edge_tolerance: float = 0.004
    """How far a footprint may overhang an open edge (the planner's goal allows 5 mm, the env 10 mm)."""
    gap_scales: tuple[float, ...] = (1.0, 0.75, 0.5)
    yaw: str = "grasp_x"
    """"grasp_x": the shorter side along world x (as the env's packer); "nearest": the board axis
    nearest the proposal's yaw."""
    capture_margin: float = 0.03
    """A proposal counts as a shelf placement when its footprint centre lies within this of the free
    board rectangle and its bottom no lower than ``below_window`` under the board top."""
    below_window: float = 0.03
    wall_height: float = 0.005
    """Shelf points this far above the board top are walls."""
    min_wall_points: int = 5
    tie: float = 0.001
    """Spots this close to the backmost one count as equally far back (then the proposal's side wins)."""
    merge: bool = True
    """Merge proposals that compact to the same pose, summing their probabilities."""
    fallback: bool = False
    """Off by default (it is a geometric proposal, not a refinement of a learned one): when none of a
    block's k proposals lands on the board, add its `board_placement` (side nearer its current
    position) with mass 1 / (k + 1)."""


@dataclass(frozen=True)
class FreeBoard:
    """The free rectangle of a shelf board: between its walls' inner faces and its open edges."""

    z: float
    xy_min: np.ndarray
    xy_max: np.ndarray
    walls: tuple[bool, bool, bool, bool]
    """Whether a wall bounds the -x, +x, -y, +y side (else it is an open edge)."""
    back: int
    """+1: the back wall (the side blocks are pushed to) is at +x; -1: at -x."""

    @property
    def centre(self) -> np.ndarray:
        return 0.5 * (self.xy_min + self.xy_max)


def estimate_free_board(points: np.ndarray, z: float | None = None, cfg: ShelfCompaction | None = None):
    """The free board rectangle from a shelf's points (SHELF_ID): the board top is the largest dense
    layer (`estimate_support_surface`, or ``z``); shelf points ``cfg.wall_height`` above it are walls.
    Each side's bound is the inner face (nearest point) of the wall points in a central band on that
    side, or, if there are none, the board layer's 1st/99th percentile (an open edge). The back is the
    walled x side opposite an open one (+x when both or neither are walled). None without points."""

    cfg = cfg or ShelfCompaction()
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) == 0:
        return None
    if z is None:
        z = estimate_support_surface(pts, which="largest").z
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


def board_spot(
    size_xy: np.ndarray, occupied: np.ndarray, board: FreeBoard, cfg: ShelfCompaction, side: int
) -> np.ndarray | None:
    """Footprint centre (2,) for an axis-aligned footprint ``size_xy`` (dx, dy) on ``board``, as far
    towards the back as it goes, then against a side wall (the one on side ``side``, +1: +y, -1: -y, if
    both have room), else against the nearest block towards ``side``; it touches walls, open edges'
    margins or ``occupied`` footprints ((n, 2, 2) xy min/max) with the gaps of ``cfg`` (or of the first
    of its ``gap_scales`` that leaves a spot). Candidates are the contact positions along each axis
    (vectorised); None if the board has no room."""
    dx, dy = (float(v) for v in size_xy)
    b = board.back
    # work in a frame with the back at +u (u = b * x)
    u_lo, u_hi = sorted((b * board.xy_min[0], b * board.xy_max[0]))
    wall_front, wall_back = (board.walls[0], board.walls[1]) if b > 0 else (board.walls[1], board.walls[0])
    (y_lo, y_hi), (wall_right, wall_left) = (board.xy_min[1], board.xy_max[1]), board.walls[2:]
    occ = np.asarray(occupied, dtype=np.float64).reshape(-1, 2, 2)
    qu = np.sort(b * occ[:, :, 0], axis=1)  # (n, 2) u min/max
    qy = occ[:, :, 1]
    eps = 1e-9
    for scale in cfg.gap_scales:
        gx, gy = scale * cfg.finger_gap, scale * cfg.side_gap

        def face(bound, wall, gap, inward):  # (contact face position, limit) of one side
            if wall:
                return bound + inward * gap, bound + inward * gap
            return bound + inward * cfg.edge_margin, bound - inward * cfg.edge_tolerance

        back_face, back_lim = face(u_hi, wall_back, gx, -1)
        front_face, front_lim = face(u_lo, wall_front, gx, 1)
        left_face, left_lim = face(y_hi, wall_left, gy, -1)
        right_face, right_lim = face(y_lo, wall_right, gy, 1)
        us = np.concatenate(
            [[back_face - dx / 2, front_face + dx / 2], qu[:, 0] - gx - dx / 2, qu[:, 1] + gx + dx / 2]
        )
        ys = np.concatenate(
            [[left_face - dy / 2, right_face + dy / 2], qy[:, 0] - gy - dy / 2, qy[:, 1] + gy + dy / 2]
        )
        cu, cy = (a.ravel() for a in np.meshgrid(us, ys, indexing="ij"))
        ok = (
            (cu + dx / 2 <= back_lim + eps)
            & (cu - dx / 2 >= front_lim - eps)
            & (cy + dy / 2 <= left_lim + eps)
            & (cy - dy / 2 >= right_lim - eps)
        )
        if len(occ):
            sep_u = np.abs(cu[:, None] - qu.mean(1)) >= 0.5 * (dx + qu[:, 1] - qu[:, 0]) + gx - eps
            sep_y = np.abs(cy[:, None] - qy.mean(1)) >= 0.5 * (dy + qy[:, 1] - qy[:, 0]) + gy - eps
            ok &= np.all(sep_u | sep_y, axis=1)
        if not ok.any():
            continue
        cu, cy = cu[ok], cy[ok]
        back = cu >= cu.max() - cfg.tie
        cu, cy = cu[back], cy[back]
        # against a side wall if there is room at this depth (the row's slack then stays between the
        # blocks, where the fingers and the placement tolerance need it), then towards ``side``
        walled = (np.abs(cy + dy / 2 - left_face) < 1e-6) | (np.abs(cy - dy / 2 - right_face) < 1e-6)
        i = int(np.lexsort((-cu, -side * cy, ~walled))[0])
        return np.array([b * cu[i], cy[i]])
    return None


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
    """The free board of the last shelf seen (the shelf never moves; planners call with node clouds)."""

    def __init__(self, cfg: ShelfCompaction):
        self.cfg, self._key, self._board = cfg, None, None

    def __call__(self, cloud: SegmentedCloud) -> FreeBoard | None:
        shelf = cloud.object_points(SHELF_ID)
        if len(shelf) == 0:
            return None
        key = (len(shelf), shelf[0].tobytes(), shelf[-1].tobytes(), shelf[len(shelf) // 2].tobytes())
        if key != self._key:
            try:
                self._board = estimate_free_board(shelf, cfg=self.cfg)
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
