"""A geometric, point-cloud-only **upper-bound baseline** placement suggester.

`GeometricPlacementOracle` proposes, for each object, placements built from the bounding boxes of the
visible points: its bbox bottom onto the top of another object's bbox (centred on that bbox), onto
free spots of the shelf surface (estimated from SHELF_ID points; with a ``shelf_packer``, packed against
the back and side walls or shelved objects, as constrained packing's definition configures it) and onto
free table spots. It looks at the cloud only — never at simulator state — but it encodes the task structure
by hand, so it stands in for a perfect learned suggester: use it to test and benchmark the planner before
the learned models are trained. It is never the default of any planner config; each task's definition
holds its `OracleConfig` (`TaskDefinition.oracle`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from spot_maniskill import se3
from spot_maniskill.cloud import SHELF_ID, TABLE_ID, SegmentedCloud
from spot_maniskill.planners.interfaces import Suggestions, normalise_probabilities
from spot_maniskill.shapes import drop_to_contact, footprint_yaw, object_boxes, object_corners
from spot_maniskill.surfaces import SupportSurface, SurfaceMemory
from spot_maniskill.symmetry import symmetry_order


class ShelfPacker(Protocol):
    """Packed board placements for the oracle (constrained packing's `compaction.ShelfPacker`)."""

    def free_board(self, cloud: SegmentedCloud, surface: SupportSurface | None = None):
        """The shelf's free board (None without shelf points); ``surface``: a known board instead."""
        ...

    def placement(
        self, cloud: SegmentedCloud, object_id: int, board, side: int, corners
    ) -> np.ndarray | None:
        """The packed board placement (4, 4) of an object towards side ``side`` (+-1), or None (no room)."""
        ...


@dataclass(frozen=True)
class OracleConfig:
    targets: tuple[str, ...] = ("stack", "shelf", "table")
    """Which kinds of placement to propose, in priority order when more than k exist."""
    yaw: str = "keep"
    """"keep" the object's yaw, or "align" it (mod 90°) with the target object / the world axes."""
    table_z: float | None = None
    """Table top height; None = median z of the table points (0.0 if there are none)."""
    workspace_min: tuple[float, float] = (-0.2, -0.2)
    workspace_max: tuple[float, float] = (0.2, 0.2)
    """xy region for table spots (intersected with the table points' extent when there are any)."""
    spot_spacing: float = 0.07
    gap: float = 0.01
    """Minimum xy clearance between a placed footprint and other objects' footprints."""
    min_move: float = 0.03
    """Table/shelf spots closer than this (xy) to where the object already is, and stacking onto the
    object it already rests on, are skipped (near no-op moves)."""
    shelf: SupportSurface | None = None
    """Shelf surface to place onto; None = estimated from the SHELF_ID points (`estimate_support_surface`)."""
    weights: tuple[float, float, float] = (2.0, 1.0, 1.0)
    """Unnormalised probability of a stack, shelf and table proposal."""
    accepts: frozenset[tuple[str, str]] | None = None
    """(host class, placed class) pairs allowed for stacking (the task's rule, e.g. a cup carries
    nothing); None: anything onto anything."""
    tops_only: bool = False
    """Stack only onto objects with nothing on or in them (from the cloud: no other object's centre over
    their footprint and above their base), as the task's rule is stated for tower tops."""
    nest: bool = True
    """Stack revolved objects (dishes, `symmetry_order` 0) by dropping them onto the visible points below
    (`drop_to_contact`): a bowl sinks into a plate instead of resting on its rim's bbox top."""
    shelf_packer: ShelfPacker | None = None
    """Replace the shelf grid spots by packed board spots (board axes, pushed to the back wall and then
    either side wall or a shelved object, with the fingers' gaps); at most two proposals, one per side.
    None: grid spots."""


class GeometricPlacementOracle:
    """Geometric upper-bound placement suggester (see module docstring). Batched over objects."""

    def __init__(self, config: OracleConfig | None = None) -> None:
        self.config = config or OracleConfig()
        self._shelf = SurfaceMemory()

    def _compacted(self, cloud, oid, board, first_side, box, corners) -> list[np.ndarray]:
        """The packed board placements of ``oid`` (first ``first_side``, then the other side), without
        duplicates and near no-op moves."""
        centre = 0.5 * (box[0] + box[1])
        out: list[np.ndarray] = []
        for side in (first_side, -first_side):
            T = self.config.shelf_packer.placement(cloud, oid, board, side, corners)
            if T is None or any(np.allclose(T, U, atol=1e-6) for U in out):
                continue
            if np.linalg.norm(se3.apply(T, centre[None])[0, :2] - centre[:2]) < self.config.min_move:
                continue
            out.append(T)
        return out

    def _surfaces(self, cloud: SegmentedCloud) -> list[tuple[str, SupportSurface]]:
        cfg = self.config
        out = []
        shelf = cloud.object_points(SHELF_ID)
        if "shelf" in cfg.targets and cfg.shelf is not None:
            out.append(("shelf", cfg.shelf))
        elif "shelf" in cfg.targets and len(shelf):
            out.append(("shelf", self._shelf(shelf)))
        if "table" in cfg.targets:
            table = cloud.object_points(TABLE_ID)
            lo, hi = np.array(cfg.workspace_min), np.array(cfg.workspace_max)
            if cfg.table_z is not None:
                z = cfg.table_z
            elif len(table):
                z = float(np.median(table[:, 2]))
            else:
                z = 0.0
            if len(table):
                lo = np.maximum(lo, table[:, :2].min(axis=0))
                hi = np.minimum(hi, table[:, :2].max(axis=0))
            out.append(("table", SupportSurface(z, tuple(lo), tuple(hi))))
        return out

    def suggest(
        self, cloud: SegmentedCloud, object_ids: list[int], k: int, rng: np.random.Generator
    ) -> list[Suggestions]:
        cfg = self.config
        ids = cloud.movable_ids
        boxes = object_boxes(cloud, ids)
        centres = 0.5 * (boxes[:, 0] + boxes[:, 1])
        yaws = {}
        if cfg.yaw == "align":
            yaws = {i: footprint_yaw(cloud.object_points(i)) for i in ids}
        surfaces = self._surfaces(cloud)
        packer = cfg.shelf_packer if "shelf" in cfg.targets else None
        board = packer.free_board(cloud, cfg.shelf) if packer is not None else None
        corners = dict(zip(ids, object_corners(cloud, ids))) if board is not None else None
        weight = dict(zip(("stack", "shelf", "table"), cfg.weights, strict=True))
        covered = (  # q carries something: another centre over its footprint, above its base
            [
                any(
                    r != q
                    and np.all((centres[r, :2] > boxes[q, 0, :2]) & (centres[r, :2] < boxes[q, 1, :2]))
                    and boxes[r, 0, 2] > boxes[q, 0, 2] + 1e-3
                    for r in range(len(ids))
                )
                for q in range(len(ids))
            ]
            if cfg.tops_only
            else []
        )
        results: list[Suggestions] = []
        for oid in object_ids:
            j = ids.index(oid)
            half = 0.5 * (boxes[j, 1] - boxes[j, 0])
            height = boxes[j, 1, 2] - boxes[j, 0, 2]
            others = [q for q in range(len(ids)) if q != j]
            cands: list[tuple] = []  # kind, target xy, bottom z, yaw (+ the transform if already known)
            if "stack" in cfg.targets:
                for q in others:
                    if cfg.tops_only and covered[q]:
                        continue
                    pair = (cloud.classes.get(ids[q], ""), cloud.classes.get(oid, ""))
                    if cfg.accepts is not None and pair not in cfg.accepts:
                        continue
                    shift = np.linalg.norm(centres[q, :2] - centres[j, :2])
                    if shift < cfg.min_move and abs(boxes[q, 1, 2] - boxes[j, 0, 2]) < 0.01:
                        continue  # already resting on q: a no-op
                    cands.append(("stack", centres[q, :2], boxes[q, 1, 2], yaws.get(ids[q], 0.0)))
            spots: list[tuple] = []
            for kind, surf in surfaces:
                if kind == "shelf" and board is not None:
                    side = 1 if rng.random() < 0.5 else -1
                    for T in self._compacted(cloud, oid, board, side, boxes[j], corners):
                        spots.append(("shelf", None, 0.0, 0.0, T))
                    continue
                lo = np.asarray(surf.xy_min) + half[:2]
                hi = np.asarray(surf.xy_max) - half[:2]
                if np.any(hi < lo):
                    continue
                xs = np.arange(lo[0], hi[0] + 1e-9, cfg.spot_spacing)
                ys = np.arange(lo[1], hi[1] + 1e-9, cfg.spot_spacing)
                grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
                free = np.linalg.norm(grid - centres[j, :2], axis=1) >= cfg.min_move
                for q in others:  # footprint overlap with objects in the layer we would occupy
                    if boxes[q, 1, 2] <= surf.z + 1e-3 or boxes[q, 0, 2] >= surf.z + height:
                        continue
                    qhalf = 0.5 * (boxes[q, 1, :2] - boxes[q, 0, :2])
                    sep = np.abs(grid - centres[q, :2]) >= half[:2] + qhalf + cfg.gap
                    free &= np.any(sep, axis=1)
                grid = grid[free]
                order = rng.permutation(len(grid))
                spots += [(kind, grid[i], surf.z, 0.0) for i in order]
            cands += sorted(spots, key=lambda c: cfg.targets.index(c[0]))  # stable: shelf before table
            cands = cands[:k]
            if not cands:
                results.append((np.zeros((0, 4, 4)), np.zeros(0)))
                continue
            xy = np.array([c[1] if c[1] is not None else centres[j, :2] for c in cands])
            t = np.column_stack([xy - centres[j, :2], np.array([c[2] for c in cands]) - boxes[j, 0, 2]])
            dyaw = np.zeros(len(cands))
            if cfg.yaw == "align":
                dyaw = se3.wrap_angle(4 * (np.array([c[3] for c in cands]) - yaws[oid])) / 4
            Ts = se3.yaw_about(centres[j], dyaw, t)
            nest = cfg.nest and symmetry_order(cloud.classes.get(oid, "")) == 0
            if nest:
                pts, support = cloud.object_points(oid), cloud.points[cloud.object_ids != oid]
            for i, c in enumerate(cands):
                if len(c) > 4:  # a compacted shelf placement
                    Ts[i] = c[4]
                elif nest and c[0] == "stack":
                    dz = drop_to_contact(se3.apply(Ts[i], pts), support)
                    if dz is not None:
                        Ts[i][2, 3] += dz
            ps = np.array([weight[c[0]] for c in cands])
            results.append((Ts, normalise_probabilities(ps)))
        return results
