"""Where a block's footprint goes on the shelf board, keeping the fingers' clearances.

`board_spot` is the packer: an axis-aligned footprint goes as far towards the back wall as it fits, then
against a side wall, touching walls, open edges' margins or occupied footprints with the gaps of
`BoardGaps`. The planner's shelf compaction and the geometric oracle (`compaction.compact_on_board`, on
boards and boxes estimated from points) and the scene sampler's row packing (`pack_rows`, on true sizes)
place blocks through it. `footprints_clear` is the clearance test it applies, shared with the
demonstrations' packed moves (`packed_board_spot`), which search a lattice instead (see there).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from spot_maniskill import se3
from spot_maniskill.scene import SceneObject
from spot_maniskill.tasks.constrained_packing.config import BoardGaps, PackingLayoutConfig
from spot_maniskill.tasks.constrained_packing.layout import footprint_aabb, grasp_side

if TYPE_CHECKING:
    from spot_maniskill.tasks.constrained_packing.shelf import ShelfConfig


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


def footprints_clear(
    lo: np.ndarray, hi: np.ndarray, occupied: np.ndarray, gap: np.ndarray, eps: float = 0.0
) -> np.ndarray:
    """Whether each footprint [``lo``, ``hi``] (..., 2) is at least ``gap`` (2,) (per axis, less ``eps``)
    away from every ``occupied`` footprint ((n, 2, 2) min/max) along one of the two axes: (...,) bool."""
    occupied = np.asarray(occupied, dtype=np.float64).reshape(-1, 2, 2)
    lo, hi = lo[..., None, :], hi[..., None, :]
    apart = (lo >= occupied[:, 1] + gap - eps) | (hi <= occupied[:, 0] - gap + eps)
    return np.all(np.any(apart, axis=-1), axis=-1)


def board_spot(
    size_xy: np.ndarray, occupied: np.ndarray, board: FreeBoard, gaps: BoardGaps, side: int
) -> np.ndarray | None:
    """Footprint centre (2,) for an axis-aligned footprint ``size_xy`` (dx, dy) on ``board``, as far
    towards the back as it goes, then against a side wall (the one on side ``side``, +1: +y, -1: -y, if
    both have room), else against the nearest block towards ``side``; it touches walls, open edges'
    margins or ``occupied`` footprints ((n, 2, 2) xy min/max) with the gaps of ``gaps`` (or of the first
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
    occ_uy = np.stack([qu, qy], axis=-1)  # (n, 2, 2) (u, y) min/max
    eps = 1e-9
    for scale in gaps.gap_scales:
        gx, gy = scale * gaps.finger_gap, scale * gaps.side_gap

        def face(bound, wall, gap, inward):  # (contact face position, limit) of one side
            if wall:
                return bound + inward * gap, bound + inward * gap
            return bound + inward * gaps.edge_margin, bound - inward * gaps.edge_tolerance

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
            lo = np.stack([cu - dx / 2, cy - dy / 2], axis=-1)
            hi = np.stack([cu + dx / 2, cy + dy / 2], axis=-1)
            ok &= footprints_clear(lo, hi, occ_uy, np.array([gx, gy]), eps)
        if not ok.any():
            continue
        cu, cy = cu[ok], cy[ok]
        back = cu >= cu.max() - gaps.tie
        cu, cy = cu[back], cy[back]
        # against a side wall if there is room at this depth (the row's slack then stays between the
        # blocks, where the fingers and the placement tolerance need it), then towards ``side``
        walled = (np.abs(cy + dy / 2 - left_face) < 1e-6) | (np.abs(cy - dy / 2 - right_face) < 1e-6)
        i = int(np.lexsort((-cu, -side * cy, ~walled))[0])
        return np.array([b * cu[i], cy[i]])
    return None


def shelf_board(shelf: ShelfConfig) -> FreeBoard:
    """The env's free board: walls at the back (+x) and the sides, the front (-x) open."""
    return FreeBoard(shelf.board_top, shelf.board_min_xy, shelf.board_max_xy, (False, True, True, True), 1)


def pack_rows(
    sizes: Sequence[Sequence[float]], shelf: ShelfConfig, layout: PackingLayoutConfig = PackingLayoutConfig()
) -> dict | None:
    """Deterministic back-to-front row packing of blocks on the free board, or None if they do not fit.

    Blocks go in rows of ``layout.row_size``, each block turned so its grasp side lies along x. All
    assignments of blocks to slots are tried; those whose rows grow in height towards the front
    (`PackingLayoutConfig.height_allowance`) are preferred, then the most slack (ties: the first). The
    chosen rows are placed back row first by `board_spot` with the layout's gaps, the rows behind counting
    as one occupied band across the board (so a row's blocks share its back line, a finger gap in front of
    the deepest block of the row behind), its blocks alternately towards the +y and the -y wall.
    Returns ``{"poses": [7-D pose per block], "rows": [[ids back->front]], "slack": m, "ratio": r,
    "height_ordered": bool}``.
    """
    n = len(sizes)
    depth = [grasp_side(s) for s in sizes]  # along world x once placed
    width = [float(max(s[0], s[1])) for s in sizes]  # along world y
    height = [float(s[2]) for s in sizes]
    best, best_score = None, (False, -np.inf)
    for perm in itertools.permutations(range(n)):
        rows = [perm[k : k + layout.row_size] for k in range(0, n, layout.row_size)]
        need_x = (
            sum(max(depth[i] for i in r) for r in rows) + layout.finger_gap * len(rows) + layout.front_margin
        )
        need_y = max(sum(width[i] for i in r) + layout.side_gap * (len(r) + 1) for r in rows)
        slack = min(shelf.board_depth - need_x, shelf.board_width - need_y)
        ordered = all(
            max(height[i] for i in a) <= min(height[i] for i in b) + layout.height_allowance
            for a, b in zip(rows[:-1], rows[1:])
        )
        score = (ordered, slack)
        if slack >= 0 and (score[0], score[1] - 1e-12) > best_score:
            best, best_score = rows, score
    if best is None:
        return None
    best_ordered, best_slack = best_score
    board, gaps = shelf_board(shelf), layout.gaps
    poses: list[list[float] | None] = [None] * n
    behind: list[list[list[float]]] = []  # the band of the rows already placed
    front = board.xy_max[0]  # its front face
    for row in best:
        placed: list[list[list[float]]] = []
        for k, i in enumerate(row):
            spot = board_spot(
                (depth[i], width[i]), np.array(behind + placed), board, gaps, 1 if k % 2 == 0 else -1
            )
            if spot is None:
                raise RuntimeError(f"pack_rows: no spot for block {i} in row {list(row)} despite the slack")
            x, y = (float(v) for v in spot)
            placed.append(
                [[x - 0.5 * depth[i], y - 0.5 * width[i]], [x + 0.5 * depth[i], y + 0.5 * width[i]]]
            )
            yaw = 0.5 * np.pi if sizes[i][0] >= sizes[i][1] else 0.0  # grasp side along world x
            z = shelf.board_top + 0.5 * sizes[i][2]
            poses[i] = [x, y, float(z), *map(float, se3.yaw_quat(yaw))]
        front = front - layout.finger_gap - max(depth[i] for i in row)
        behind = [[[front, board.xy_min[1]], [board.xy_max[0], board.xy_max[1]]]]
    ratio = sum(s[0] * s[1] for s in sizes) / shelf.board_area
    return {
        "poses": poses,
        "rows": [list(r) for r in best],
        "slack": float(best_slack),
        "ratio": float(ratio),
        "height_ordered": bool(best_ordered),
    }


def packed_board_spot(
    block: SceneObject,
    shelved: Sequence[SceneObject],
    shelf: ShelfConfig,
    layout: PackingLayoutConfig = PackingLayoutConfig(),
    rng: np.random.Generator | None = None,
    grid: float = 0.004,
    yaw_noise_deg: float = 2.0,
) -> np.ndarray | None:
    """A packed board pose (7,) for ``block`` among the ``shelved`` blocks (demonstrations), or None if
    there is no room.

    The block is turned with its grasp side along x (either way round, yaw noise N(0, ``yaw_noise_deg``)),
    then put at the free spot furthest back (the back wall at +x), ties within ``grid`` broken towards a
    random side wall. The clearances are the layout's: the finger gap along x (behind the block and to the
    shelved blocks' footprint AABBs), the side gap along y, the front margin from the open front
    (`footprints_clear`). Spots are searched on a ``grid`` (m) lattice from the back-right corner, without
    `board_spot`'s preference for a wall: a block lands up to ``grid`` short of contact where `board_spot`
    would make contact, as a person tidying a shelf packs it."""
    rng = rng if rng is not None else np.random.default_rng()
    yaw = (0.5 * np.pi if block.size[0] >= block.size[1] else 0.0) + rng.choice([0.0, np.pi])
    yaw += rng.normal(0.0, np.deg2rad(yaw_noise_deg))
    half = 0.5 * np.abs(se3.rot_z(yaw)[:2, :2]) @ np.array(block.size[:2])
    lo = shelf.board_min_xy + half + np.array([layout.front_margin, layout.side_gap])
    hi = shelf.board_max_xy - half - np.array([layout.finger_gap, layout.side_gap])
    if np.any(hi < lo):
        return None
    xs = np.arange(hi[0], lo[0] - 1e-9, -grid)
    ys = np.arange(lo[1], hi[1] + 1e-9, grid)
    cx, cy = np.meshgrid(xs, ys, indexing="ij")
    c = np.stack([cx, cy], axis=-1)
    occupied = np.array([footprint_aabb(o) for o in shelved]).reshape(-1, 2, 2)
    free = footprints_clear(c - half, c + half, occupied, np.array([layout.finger_gap, layout.side_gap]))
    if not free.any():
        return None
    back = cx[free].max()
    row = free & (cx > back - grid - 1e-9)
    y = cy[row].max() if rng.random() < 0.5 else cy[row].min()
    x = cx[row & (cy == y)].max()
    return np.array([x, y, shelf.board_top + 0.5 * block.size[2], *se3.yaw_quat(yaw)], dtype=np.float64)
