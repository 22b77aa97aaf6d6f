"""Adapters from the learned models to the planner's suggester protocols (`planners/interfaces.py`).

- `LearnedObjectSuggester.object_probabilities(cloud) -> {id: p}`: all objects in one forward pass.
- `LearnedPlacementSuggester.suggest(cloud, object_ids, k, rng) -> [(T (k,4,4), p (k,)), ...]`: all
  requested objects are one batch of the placement model (TAXPose-D-lite or dense head); transforms are
  world frame (new_points = T @ points); p is each sample's mode mass, normalised over its k.
  Post-processing per class (`symmetry.py`): 4-fold symmetric objects (blocks) get a geometric yaw
  snap to the support they land on; order-0 objects (plates, bowls) keep their yaw; an optional yaw
  clip about the object centroid (SPOT: +-45 deg for blocks).
- Shelf packing (`ShelfCompaction`, on for the envs in `COMPACTION_ENVS`): a block placement that lands
  over the shelf board is turned to the board axes (grasp side along x), rested on the board and slid
  towards the back wall and a side wall until it touches a wall or a shelved block, keeping the fingers'
  clearance (`compact_on_board`); the board's free rectangle comes from the shelf points
  (`estimate_free_board`). Proposals that compact to the same pose are merged (their p summed).
- `LearnedDeviationEstimator.deviations(cloud, actions) -> (B,)`: all actions in one forward pass.
`from_checkpoints(env)` loads all three from ``assets/checkpoints/<env>/`` (errors name the command).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from spot_maniskill import se3
from spot_maniskill.cloud import SHELF_ID, CloudError, SegmentedCloud
from spot_maniskill.learning.checkpoints import default_path, load_checkpoint
from spot_maniskill.learning.placement import build_batch, to_world
from spot_maniskill.learning.symmetry import symmetry_order
from spot_maniskill.shapes import corner_bounds, drop_to_contact, object_corners, oriented_box


def _fast_cpu() -> None:
    """Flush subnormal floats to zero: tiny softmax masses otherwise make CPU inference much slower."""
    torch.set_flush_denormal(True)


class LearnedObjectSuggester:
    def __init__(self, model, seed: int = 0):
        self.model, self.seed = model, seed
        _fast_cpu()

    def object_probabilities(self, cloud: SegmentedCloud) -> dict[int, float]:
        if not cloud.movable_ids:
            return {}
        return self.model.probabilities(cloud, seed=self.seed)


def _orientation(points: np.ndarray, order: int) -> float:
    """numpy twin of `ops.symmetric_yaw` for one point set (orientation mod 2*pi/order)."""
    xy = points[:, :2] - points[:, :2].mean(0)
    phi = np.arctan2(xy[:, 1], xy[:, 0])
    r2 = (xy**2).sum(1)
    return float(np.arctan2((r2 * np.sin(order * phi)).sum(), (r2 * np.cos(order * phi)).sum()) / order)


def snap_yaw(
    T: np.ndarray, cloud: SegmentedCloud, object_id: int, order: int, radius: float = 0.04
) -> np.ndarray:
    """Geometric yaw snap: rotate the placed object about its goal centroid so that its orientation
    (mod 2*pi/order) matches that of the object it lands on (nearest in xy within ``radius`` and below
    it). Unchanged for order 0/1 or when it lands on a support (table/shelf)."""
    if order < 2:
        return T
    pts = cloud.object_points(object_id)
    placed = se3.apply(T, pts.astype(np.float64))
    g = placed.mean(0)
    best, best_d = None, radius
    for oid in cloud.movable_ids:
        if oid == object_id:
            continue
        q = cloud.object_points(oid)
        c = q.mean(0)
        d = float(np.linalg.norm(c[:2] - g[:2]))
        if d < best_d and c[2] < g[2]:
            best, best_d = q, d
    if best is None:
        return T
    period = 2 * math.pi / order
    delta = (_orientation(best, order) - _orientation(placed, order) + period / 2) % period - period / 2
    return se3.yaw_about(g, delta) @ T


def fold_yaw(T: np.ndarray, centroid: np.ndarray, order: int) -> np.ndarray:
    """Replace T's yaw by the symmetric equivalent in [-pi/order, pi/order) about the goal centroid."""
    yaw = float(se3.yaw_of(T))
    period = 2 * math.pi / order
    folded = (yaw + period / 2) % period - period / 2
    goal = se3.apply(T, centroid[None])[0]
    return se3.yaw_about(goal, folded - yaw) @ T


def clip_yaw(T: np.ndarray, centroid: np.ndarray, max_yaw: float) -> np.ndarray:
    """Clip the yaw of T expressed about the object's centroid to +-max_yaw (keeps the target centroid)."""
    yaw = float(se3.yaw_of(T))
    if abs(yaw) <= max_yaw:
        return T
    target = se3.apply(T, centroid[None].astype(np.float64))[0]
    new = se3.yaw_about(centroid, float(np.clip(yaw, -max_yaw, max_yaw)))
    new[:3, 3] += target - se3.apply(new, centroid[None].astype(np.float64))[0]
    return new


def snap_to_support(
    T: np.ndarray,
    cloud: SegmentedCloud,
    oid: int,
    corners: dict[int, np.ndarray],
    order: int,
    z_window: float = 0.03,
) -> np.ndarray:
    """Geometric refinement of a learned placement (the network's translations are good to ~1-3 cm,
    stacking needs < 1.5 cm): if the placed object's centre lands over another object's footprint with
    its bottom near that object's top, centre it there in xy and rest it on that top; else, if its bottom
    is near the support points (table, shelf) under it, rest it on them. Dishes (``order`` 0) nest, so
    they are centred in xy on the dish they land over and then dropped onto the visible points under them
    (`drop_to_contact`: into the dish, or onto the table). ``corners``: oriented-box corners per id."""
    if order == 0:
        centre = se3.apply(T, corners[oid])[:, :2].mean(axis=0)
        host = next(_hosts_under(centre, corners, oid), None)
        if host is not None:
            T = se3.make_transform(np.eye(3), [*(host[0] - centre), 0.0]) @ T
        pts = se3.apply(T, cloud.object_points(oid).astype(np.float64))
        dz = drop_to_contact(pts, cloud.points[cloud.object_ids != oid])
        return se3.make_transform(np.eye(3), [0.0, 0.0, dz]) @ T if dz is not None else T
    placed = se3.apply(T, corners[oid])
    bottom, centre = placed[:, 2].min(), placed[:, :2].mean(axis=0)
    shift = np.zeros(3)
    for oxy, oc in _hosts_under(centre, corners, oid):
        if abs(bottom - oc[:, 2].max()) < z_window:
            shift[:2] = oxy - centre
            shift[2] = oc[:, 2].max() - bottom
            return se3.make_transform(np.eye(3), shift) @ T
    support = cloud.points[cloud.object_ids < 0]
    half = 0.5 * float((placed[:, :2].max(axis=0) - placed[:, :2].min(axis=0)).min())
    under = support[np.linalg.norm(support[:, :2] - centre, axis=1) < half]
    under = under[np.abs(under[:, 2] - bottom) < z_window]
    if len(under):
        shift[2] = float(np.median(under[:, 2])) - bottom
    return se3.make_transform(np.eye(3), shift) @ T


def _hosts_under(centre: np.ndarray, corners: dict[int, np.ndarray], oid: int):
    """The objects whose footprint the placed object's xy ``centre`` lands well inside (within 0.35 of
    their narrower side of their footprint centre): (footprint centre, corners), in ``corners`` order."""
    for other, oc in corners.items():
        ext = oc[:, :2].max(axis=0) - oc[:, :2].min(axis=0)
        oxy = oc[:, :2].mean(axis=0)
        if other != oid and np.linalg.norm(centre - oxy) < 0.35 * float(ext.min()):
            yield oxy, oc


@dataclass(frozen=True)
class ModeSampling:
    """How the dense head turns its per-point distribution into k modes (`DenseHead.sample`)."""

    min_segment_mass: float = 0.0
    """Every support with at least this share of the probability gets its own mode (0: off)."""
    radius_scale: float = 0.0
    """Suppression radius in units of the moved object's xy radius (0: the checkpoint's fixed radius)."""
    table_radius: float = 0.0
    """Least suppression radius (m) around a pick on the table (0: as on objects)."""

    def options(self) -> dict[str, float]:
        """Keyword arguments of `DenseHead.sample`; none for the defaults, so any model's call stays plain."""
        return asdict(self) if self != ModeSampling() else {}


MODE_SAMPLING = {
    "SpotTableBussing-v1": ModeSampling(min_segment_mass=0.05, radius_scale=1.0),
    "SpotBlockStacking-v1": ModeSampling(table_radius=0.08),
}
"""Per env. Bussing needs both segment seeds and a radius: a plate onto the cup topping a half-hidden
stack, or the reference plate back onto the table, carry 5-20 % of the mass but lost all k picks to the
table / the fully visible plate, and the table picks of a plate bunched within 3 cm of each other.
Blocks: table picks at least 8 cm apart (the demos' block spacing, 1.6 block widths), object picks 3 cm
as trained; on the held-out demos WTA@10 over table spots fell from 7.9 to 5.6 cm, on blocks unchanged
(`benchmarks/results/model_metrics`)."""


# --- shelf packing: compaction of board placements -----------------------------------------------------
COMPACTION_ENVS = ("SpotConstrainedPacking-v1",)
"""Envs whose learned placement suggester compacts shelf placements by default (`_loader`)."""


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
    from spot_maniskill.planners.heuristics import estimate_support_surface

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


def merge_duplicates(Ts: np.ndarray, p: np.ndarray, tol: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Merge transforms equal to within ``tol`` (first occurrence kept, probabilities summed)."""
    first: dict[tuple, int] = {}
    index, mass = [], []
    for i, T in enumerate(Ts):
        key = tuple(np.round(np.asarray(T)[:3].ravel() / tol).astype(np.int64).tolist())
        if key in first:
            mass[first[key]] += float(p[i])
        else:
            first[key] = len(index)
            index.append(i)
            mass.append(float(p[i]))
    return Ts[index], np.array(mass)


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


class LearnedPlacementSuggester:
    """``compaction``: a `ShelfCompaction` (True: the defaults) to pack block placements that land over a
    shelf board (`compact_on_board`), or None/False (off; the loader turns it on for `COMPACTION_ENVS`).
    ``modes``: how the dense head picks its k modes (`ModeSampling`; the loader uses `MODE_SAMPLING`)."""

    def __init__(
        self,
        model,
        snap: bool = True,
        max_yaw_deg: float | None = None,
        compaction: ShelfCompaction | bool | None = None,
        modes: ModeSampling | None = None,
    ):
        self.modes = modes or ModeSampling()
        self.model, self.snap, self.max_yaw = (
            model,
            snap,
            None if max_yaw_deg is None else math.radians(max_yaw_deg),
        )
        if compaction is True:
            compaction = ShelfCompaction()
        self.compaction: ShelfCompaction | None = compaction or None
        self._board = _BoardCache(self.compaction) if self.compaction is not None else None
        _fast_cpu()

    def suggest(
        self, cloud: SegmentedCloud, object_ids: list[int], k: int, rng: np.random.Generator
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        if not object_ids:
            return []
        seed = int(rng.integers(2**31))
        nrng, gen = np.random.default_rng(seed), torch.Generator().manual_seed(seed)
        items = [(cloud, int(o), None, None) for o in object_ids]
        cfg = self.model.cfg
        with torch.no_grad():
            b = build_batch(items, cfg.n_action, cfg.n_anchor, nrng, gen, augment=False)
            out = self.model.sample(b, k, **self.modes.options())  # only the dense head takes options
        Tw = to_world(out["T"], b.frame)  # (B, k, 4, 4)
        probs = out["prob"].double().numpy()
        need = self.snap or self.compaction is not None
        corners = dict(zip(cloud.movable_ids, object_corners(cloud, cloud.movable_ids))) if need else {}
        board = self._board(cloud) if self._board is not None else None
        result = []
        for i, oid in enumerate(object_ids):
            order = symmetry_order(cloud.classes.get(int(oid), ""))
            Ts = []
            for T in Tw[i]:
                T = np.array(T, dtype=np.float64)
                if order == 0:  # rotationally symmetric: keep the current yaw
                    c = cloud.object_points(oid).astype(np.float64).mean(0)
                    g = se3.apply(T, c[None])[0]
                    T = se3.make_transform(np.eye(3), g - c)
                else:
                    if self.snap:
                        T = snap_yaw(T, cloud, oid, order)
                    if order >= 2:  # fold to the smallest equivalent yaw (less wrist rotation)
                        T = fold_yaw(T, cloud.object_points(oid).astype(np.float64).mean(0), order)
                if self.max_yaw is not None:
                    T = clip_yaw(T, cloud.object_points(oid).astype(np.float64).mean(0), self.max_yaw)
                if self.snap:
                    T = snap_to_support(T, cloud, int(oid), corners, order)
                Ts.append(T)
            p = probs[i] / max(probs[i].sum(), 1e-12)
            Ts = np.stack(Ts)
            if board is not None and order >= 2:
                Ts, moved = compact_on_board(Ts, cloud, int(oid), board, self.compaction, corners)
                if self.compaction.merge and moved.any():
                    Ts, p = merge_duplicates(Ts, p)
                if self.compaction.fallback and not moved.any():
                    y = cloud.object_points(oid)[:, 1].mean()
                    T = board_placement(
                        cloud, int(oid), board, self.compaction, 1 if y >= board.centre[1] else -1, corners
                    )
                    if T is not None:
                        n = len(p)
                        Ts, p = np.concatenate([Ts, T[None]]), np.r_[p * n / (n + 1), 1 / (n + 1)]
            result.append((Ts, p))
        return result


class LearnedDeviationEstimator:
    def __init__(self, model, scaler=None, seed: int = 0):
        self.model, self.scaler, self.seed = model, scaler, seed
        _fast_cpu()

    def deviations(self, cloud: SegmentedCloud, actions) -> np.ndarray:
        if not actions:
            return np.zeros(0, dtype=np.float64)
        return self.model.predict(cloud, [(int(o), np.asarray(T)) for o, T in actions], seed=self.seed)


def mode_sampling(kind: str, env: str) -> ModeSampling | None:
    """The env's `MODE_SAMPLING` for the dense head; TAXPose-D samples its latent its own way."""
    return MODE_SAMPLING.get(env) if kind == "dense_head" else None


def from_checkpoints(env: str, placement: str = "dense_head", root: str | Path | None = None):
    """-> (object suggester, placement suggester, deviation estimator) from the env's checkpoints."""

    def path(kind):
        return Path(root) / env / f"{kind}.pt" if root is not None else default_path(env, kind)

    obj, _ = load_checkpoint(path("object_suggester"), "object_suggester", env)
    pl, _ = load_checkpoint(path(placement), placement, env)
    mde, man = load_checkpoint(path("mde"), "mde", env)
    from spot_maniskill.learning.mde import LabelScaler

    scaler = LabelScaler(**man["scaler"]) if man.get("scaler") else None
    return (
        LearnedObjectSuggester(obj),
        LearnedPlacementSuggester(pl, compaction=env in COMPACTION_ENVS, modes=mode_sampling(placement, env)),
        LearnedDeviationEstimator(mde, scaler),
    )


def _loader(env_id: str, path: Path):
    from spot_maniskill.learning.checkpoints import read_checkpoint

    kind = read_checkpoint(path, None, env_id)["kind"]
    model, manifest = load_checkpoint(path, kind, env_id)
    if kind in ("taxposed", "dense_head"):
        return LearnedPlacementSuggester(
            model, compaction=env_id in COMPACTION_ENVS, modes=mode_sampling(kind, env_id)
        )
    if kind == "object_suggester":
        return LearnedObjectSuggester(model)
    from spot_maniskill.learning.mde import LabelScaler

    return LearnedDeviationEstimator(
        model, LabelScaler(**manifest["scaler"]) if manifest.get("scaler") else None
    )


def register_loaders() -> bool:
    """Register the loaders with `planners.factories` (kinds "placement", "object", "deviation").
    Idempotent; returns False if the planner package is not importable."""
    try:
        from spot_maniskill.planners.factories import register_learned_loader
    except ImportError:
        return False
    for kind in ("placement", "object", "deviation"):
        register_learned_loader(kind, _loader)
    return True


register_loaders()
