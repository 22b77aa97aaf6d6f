"""Per-task heuristic, goal and goal-score functions, computed from the segmented point cloud only.

Every task works on axis-aligned bounding boxes of the objects' visible points, so the planner can
evaluate a whole batch of children at once: ``TaskSpec.evaluate(boxes (B, M, 2, 3), context)`` returns
heuristic (B,), goal (B,) and score (B,) arrays. ``TaskSpec.prepare(cloud, ids)`` binds a task to one
scene (which column is which object, static surfaces) and raises `CloudError` naming any object the
goal needs that has no points. ``heuristic(cloud)``, ``goal(cloud)`` and ``score(cloud)`` are the
one-cloud conveniences (e.g. to check rendered clouds).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from spot_maniskill.cloud import SHELF_ID, CloudError, SegmentedCloud
from spot_maniskill.scene import Scene
from spot_maniskill.shapes import object_boxes
from spot_maniskill.tableware_rules import ACCEPTS


@dataclass(frozen=True)
class TaskValues:
    heuristic: np.ndarray
    goal: np.ndarray
    score: np.ndarray


def box_centres(boxes: np.ndarray) -> np.ndarray:
    """Bounding-box midpoints (..., 3) of boxes (..., 2, 3)."""
    return 0.5 * (boxes[..., 0, :] + boxes[..., 1, :])


def class_matches(name: str, kind: str) -> bool:
    """``plate`` matches ``plate``, ``plate_1``, ``plate2``."""
    return name == kind or name.startswith(kind)


def _lookup(cloud: SegmentedCloud, ids: list[int], object_id: int, why: str) -> int:
    if object_id not in cloud.classes:
        raise CloudError(f"object id {object_id} is not in the scene (classes: {cloud.classes}); {why}")
    if object_id not in ids:
        raise CloudError(
            f"object {cloud.classes[object_id]}#{object_id} has no visible points (fully occluded?); {why}"
        )
    return ids.index(object_id)


# --- support surfaces ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class SupportSurface:
    """A horizontal surface: top height and xy extent (axis-aligned)."""

    z: float
    xy_min: tuple[float, float]
    xy_max: tuple[float, float]

    def contains_xy(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        lo, hi = np.asarray(self.xy_min) + margin, np.asarray(self.xy_max) - margin
        return np.all((xy >= lo) & (xy <= hi), axis=-1)

    def distance_xy(self, xy: np.ndarray) -> np.ndarray:
        """xy distance to the surface rectangle (0 inside)."""
        lo, hi = np.asarray(self.xy_min), np.asarray(self.xy_max)
        d = np.maximum(np.maximum(lo - xy, xy - hi), 0.0)
        return np.linalg.norm(d, axis=-1)

    @property
    def centre_xy(self) -> np.ndarray:
        return 0.5 * (np.asarray(self.xy_min) + np.asarray(self.xy_max))


def estimate_support_surface(
    points: np.ndarray, bin_size: float = 0.005, density: float = 0.5, which: str = "highest"
) -> SupportSurface:
    """The highest (or lowest) dense horizontal layer of ``points`` (e.g. the shelf's points).

    A z histogram with ``bin_size`` bins; bins holding at least ``density`` × the fullest bin are
    dense; contiguous dense bins form a layer. The surface height is the median z of the chosen layer's
    points and its extent their 1st–99th xy percentiles. Vertical walls spread over many bins and so do
    not form layers; a cupboard roof does, so pass ``which="lowest"`` or explicit parameters if the
    highest layer is not the one objects rest on.
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) == 0:
        raise CloudError("no support points to estimate a surface from")
    z = pts[:, 2]
    edges = np.arange(z.min(), z.max() + 2 * bin_size, bin_size)
    counts, edges = np.histogram(z, bins=edges)
    dense = counts >= density * counts.max()
    layers, start = [], None
    for i, d in enumerate(np.append(dense, False)):
        if d and start is None:
            start = i
        elif not d and start is not None:
            layers.append((start, i))
            start = None
    if which not in ("highest", "lowest", "largest"):
        raise ValueError(f"which must be 'highest', 'lowest' or 'largest', got {which!r}")
    if which == "largest":
        # The layer covering the most 1 cm xy cells: a board, not the thin tops of its walls, even when
        # objects on the board hide much of it.
        def cells(layer):
            sel = pts[(z >= edges[layer[0]]) & (z <= edges[layer[1]])]
            return len(np.unique(np.floor(sel[:, :2] / 0.01).astype(np.int64), axis=0))

        a, b = max(layers, key=cells)
    else:
        a, b = layers[-1] if which == "highest" else layers[0]
    sel = pts[(z >= edges[a]) & (z <= edges[b])]
    if which == "largest":
        sel = pts[z >= edges[a] - bin_size]  # extent from everything at or above the board: its front face
        # and walls bound it even where objects hide the board itself
    lo, hi = np.percentile(sel[:, :2], 1, axis=0), np.percentile(sel[:, :2], 99, axis=0)
    z_top = float(np.median(pts[(z >= edges[a]) & (z <= edges[b]), 2]))
    return SupportSurface(z_top, (float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1])))


# --- task specs ---------------------------------------------------------------------------------------
@dataclass
class TaskSpec:
    """A task's heuristic/goal/score from points. Subclasses implement `prepare` and `evaluate`."""

    env_id: ClassVar[str] = ""
    default_k: ClassVar[int] = 10
    collision_grid: ClassVar[dict[str, Any]] = {}
    """`CollisionConfig` fields for this task: the voxel grid's size for its workspace, and the top-down
    feasibility pruning (``max_overhang``, ``accepts``)."""
    uses_deviation: ClassVar[bool] = True
    """Whether SPOT's default config loads a learned deviation estimator for this task."""
    heuristic_kinds: ClassVar[tuple[str, ...]] = ()
    """Allowed values of a ``heuristic_kind`` field, where the task has one (checked on construction)."""

    def __post_init__(self) -> None:
        kind = getattr(self, "heuristic_kind", None)
        if self.heuristic_kinds and kind not in self.heuristic_kinds:
            allowed = " or ".join(repr(k) for k in self.heuristic_kinds)
            raise ValueError(f"heuristic_kind must be {allowed}, got {kind!r}")

    def prepare(self, cloud: SegmentedCloud, ids: list[int]) -> Any:
        raise NotImplementedError

    def evaluate(self, boxes: np.ndarray, context: Any) -> TaskValues:
        raise NotImplementedError

    # one-cloud conveniences
    def evaluate_cloud(self, cloud: SegmentedCloud) -> tuple[float, bool, float]:
        ids = cloud.movable_ids
        ctx = self.prepare(cloud, ids)
        v = self.evaluate(object_boxes(cloud, ids)[None], ctx)
        return float(v.heuristic[0]), bool(v.goal[0]), float(v.score[0])

    def heuristic(self, cloud: SegmentedCloud) -> float:
        return self.evaluate_cloud(cloud)[0]

    def goal(self, cloud: SegmentedCloud) -> bool:
        return self.evaluate_cloud(cloud)[1]

    def score(self, cloud: SegmentedCloud) -> float:
        return self.evaluate_cloud(cloud)[2]


@dataclass
class BlockStackingTask(TaskSpec):
    """Reference §2.1: h counts blocks not yet in place, bottom-up; goal iff every block is in place.

    Block pose = bbox midpoint of its visible points. The bottom block is in place if its centre is
    within ``z_tol`` of ``table_z + block_size / 2``; each block above is in place (only if the one below
    is) when its centre is ``block_size`` ± ``z_tol`` above and within ``xy_tol`` in xy of the one below.
    ``heuristic_kind="out_of_place"`` (the paper) stops there. ``"moves"`` (default) also counts a second
    move for an out-of-place block resting above a block that the goal puts below it, unless it sits
    right on its own goal support and that support is in place (then one move re-aligns it): it must
    leave before the blocks between can be stacked, and come back after. Still a lower bound on the moves
    left, and it makes unstacking moves visible progress instead of a plateau of equal h.
    Score (multi-goal selection) = −Σ xy distances of the blocks to the bottom block's centre.
    """

    env_id: ClassVar[str] = "SpotBlockStacking-v1"
    default_k: ClassVar[int] = 10
    order: list[str] = field(default_factory=lambda: ["red_block", "green_block", "blue_block"])
    """Class names top -> bottom."""
    table_z: float = 0.0
    block_size: float = 0.05
    z_tol: float = 0.01
    xy_tol: float = 0.015
    heuristic_kind: str = "moves"
    """"moves" (blocks out of place + blocks that must leave first) or "out_of_place" (the paper)."""
    heuristic_kinds: ClassVar[tuple[str, ...]] = ("moves", "out_of_place")

    def prepare(self, cloud: SegmentedCloud, ids: list[int]) -> np.ndarray:
        cols = []
        for name in self.order:
            cand = cloud.ids_of_class(name)
            if not cand:
                raise CloudError(f"no {name} in the scene (classes: {cloud.classes}); the goal needs it")
            cols.append(_lookup(cloud, ids, cand[0], "the block-stacking goal needs it"))
        return np.array(cols)

    def evaluate(self, boxes: np.ndarray, context: np.ndarray) -> TaskValues:
        c = box_centres(boxes[:, context])  # (B, n, 3), top -> bottom
        n, s = c.shape[1], self.block_size
        bottom = c[:, -1]
        placed = np.zeros(c.shape[:2], dtype=bool)
        placed[:, -1] = np.abs(bottom[:, 2] - (self.table_z + s / 2)) < self.z_tol
        for i in range(n - 2, -1, -1):
            up, lo = c[:, i], c[:, i + 1]
            placed[:, i] = (
                placed[:, i + 1]
                & (np.abs(up[:, 2] - lo[:, 2] - s) < self.z_tol)
                & (np.linalg.norm(up[:, :2] - lo[:, :2], axis=1) < self.xy_tol)
            )
        out = ~placed
        h = out.sum(axis=1).astype(np.float64)
        if self.heuristic_kind == "moves":
            # above[b, i, j]: block i rests above block j (higher, overlapping footprint); j > i: the goal
            # puts j below i, so i must leave before the blocks between them can be stacked (or j moved)
            higher = c[:, :, None, 2] > c[:, None, :, 2] + s / 2
            overlap = np.linalg.norm(c[:, :, None, :2] - c[:, None, :, :2], axis=-1) < s
            later = np.triu(np.ones((n, n), dtype=bool), k=1)[None]
            must_leave = (higher & overlap & later).any(axis=2) & out
            # ... unless it sits right on its goal support, which is in place: one move re-aligns it
            on_support = np.zeros_like(placed)
            on_support[:, :-1] = (
                placed[:, 1:]
                & (np.abs(c[:, :-1, 2] - c[:, 1:, 2] - s) < self.z_tol)
                & (np.linalg.norm(c[:, :-1, :2] - c[:, 1:, :2], axis=-1) < s)
            )
            h = h + (must_leave & ~on_support).sum(axis=1)
        score = -np.linalg.norm(c[:, :, :2] - bottom[:, None, :2], axis=2).sum(axis=1)
        return TaskValues(h, ~out.any(axis=1), score)


@dataclass
class TableBussingTask(TaskSpec):
    """Reference §2.2 with bbox centres everywhere (the reference's heuristic used centroids while its
    goal used bbox centres, so h was not 0 at goals; here both use bbox midpoints).

    Reference = ``reference_id`` if given, else the lowest-id plate (else the lowest-id bowl).
    ``heuristic_kind="distance"`` (the paper): h = Σ xy distances of the other plates/bowls/cups to the
    reference centre (continuous, metres). ``"moves"`` (default): h counts moves, like the block-stacking
    heuristic — objects not yet on the reference (outside tolerance or not above it), plus one if the
    reference is not on the table, plus a tie-breaker < 0.1 (mean distance, capped at 1 m, × 0.1). A move
    costs about 1 in SPOT's g, while it shortens the distance sum by only 0.1-0.3 m, so the distance
    heuristic leaves A* close to uniform-cost search.
    Goal iff every plate and bowl is within ``stack_tol`` and every cup within ``cup_tol`` of it (with a
    bowl reference cups use ``stack_tol``). h > 0 at most goal states: the goal test is `goal`, never h == 0.
    Other classes are ignored. Score = −h.
    """

    env_id: ClassVar[str] = "SpotTableBussing-v1"
    default_k: ClassVar[int] = 3
    collision_grid: ClassVar[dict[str, Any]] = {
        "size_xy": 0.8,
        "max_overhang": 0.01,
        "accepts": ACCEPTS,
        "support_tolerance": 0.005,
    }
    reference_id: int | None = None
    stack_tol: float = 0.06
    cup_tol: float = 0.09
    kinds: tuple[str, ...] = ("plate", "bowl", "cup")
    table_z: float = 0.0
    table_tol: float = 0.015
    """The reference counts as on the table when its lowest point is within this of the table top."""
    min_rise: float = -0.001
    """An object counts as on the reference when its lowest point is at least this above the reference's
    (both lowest *visible* points: a bowl nested in the plate shows its lowest point only ~2 mm above
    the plate's rim edge, its foot hidden inside; 3 mm ruled every such state out of the goal)."""
    heuristic_kind: str = "moves"
    """"moves" (objects still to move, in move units) or "distance" (the paper's Σ xy distances)."""
    heuristic_kinds: ClassVar[tuple[str, ...]] = ("moves", "distance")

    def prepare(self, cloud: SegmentedCloud, ids: list[int]) -> tuple[int, np.ndarray, np.ndarray]:
        why = "the table-bussing goal needs it"
        known = cloud.known_movable_ids
        kind = {i: next((k for k in self.kinds if class_matches(cloud.classes[i], k)), None) for i in known}
        ref = self.reference_id
        if ref is None:
            for want in ("plate", "bowl"):
                cand = [i for i in known if kind[i] == want]
                if cand:
                    ref = cand[0]
                    break
        if ref is None:
            raise CloudError(f"no plate or bowl to bus onto (classes: {cloud.classes})")
        rcol = _lookup(cloud, ids, ref, "it is the table-bussing reference")
        cols, tols = [], []
        for i in known:
            if i == ref or kind[i] is None:
                continue
            cols.append(_lookup(cloud, ids, i, why))
            tols.append(self.cup_tol if kind[i] == "cup" and kind[ref] == "plate" else self.stack_tol)
        return rcol, np.array(cols, dtype=int), np.array(tols)

    def evaluate(self, boxes: np.ndarray, context: tuple[int, np.ndarray, np.ndarray]) -> TaskValues:
        rcol, cols, tols = context
        c = box_centres(boxes)[..., :2]
        d = np.linalg.norm(c[:, cols] - c[:, rcol : rcol + 1], axis=2)  # (B, n)
        dist = d.sum(axis=1)
        # On it, not merely over it: every other object's bottom above the reference's, and the
        # reference on the table (else sliding the reference under a tower would count as bussing).
        bottoms = boxes[..., 0, 2]
        ref_bottom = bottoms[:, rcol]
        above_each = bottoms[:, cols] >= ref_bottom[:, None] + self.min_rise
        ref_on_table = ref_bottom <= self.table_z + self.table_tol
        goal = np.all(d < tols, axis=1) & np.all(above_each, axis=1) & ref_on_table
        if self.heuristic_kind == "distance":
            h = dist
        else:
            off = ((d >= tols) | ~above_each).sum(axis=1) + ~ref_on_table
            h = off + 0.1 * np.minimum(dist / max(len(cols), 1), 1.0)
        return TaskValues(h, goal, -dist)


@dataclass
class ConstrainedPackingTask(TaskSpec):
    """Every object whose class starts with ``block_prefix`` must rest on the shelf surface.

    The surface (height, xy extent) is ``shelf_z``/``shelf_xy_min``/``shelf_xy_max`` if given, else
    estimated from the SHELF_ID points (`estimate_support_surface`, highest dense layer). A block is on
    the shelf when its bbox bottom is within ``z_tol`` of the surface and its bbox footprint lies inside
    the extent (see ``footprint``) — which also rules out blocks stacked on each other. h = number of blocks
    not on the shelf + a tie-breaker < 0.1 (their mean distance to the surface, capped at 1 m, × 0.1).
    Score = −Σ |bottom − surface z| (flush placements first).
    """

    env_id: ClassVar[str] = "SpotConstrainedPacking-v1"
    default_k: ClassVar[int] = 5
    collision_grid: ClassVar[dict[str, Any]] = {"size_xy": 0.8}
    uses_deviation: ClassVar[bool] = False  # the paper plans packing without an MDE
    block_prefix: str = "block"
    shelf_z: float | None = None
    shelf_xy_min: tuple[float, float] | None = None
    shelf_xy_max: tuple[float, float] | None = None
    surface: str = "largest"
    z_tol: float = 0.01
    footprint: bool = True
    """Require the whole bbox footprint inside the surface extent (± ``xy_tol``), as the env's
    ``evaluate()`` does; False = only the bbox centre inside the extent shrunk by ``margin``."""
    xy_tol: float = 0.005
    margin: float = 0.0

    def shelf_surface(self, cloud: SegmentedCloud) -> SupportSurface:
        if self.shelf_z is not None and self.shelf_xy_min is not None and self.shelf_xy_max is not None:
            return SupportSurface(self.shelf_z, tuple(self.shelf_xy_min), tuple(self.shelf_xy_max))
        shelf = cloud.object_points(SHELF_ID)
        if len(shelf) == 0:
            raise CloudError("no shelf points (id SHELF_ID=-2) and no shelf_z/shelf_xy_* given")
        est = estimate_support_surface(shelf, which=self.surface)
        return SupportSurface(
            est.z if self.shelf_z is None else self.shelf_z,
            est.xy_min if self.shelf_xy_min is None else tuple(self.shelf_xy_min),
            est.xy_max if self.shelf_xy_max is None else tuple(self.shelf_xy_max),
        )

    def prepare(self, cloud: SegmentedCloud, ids: list[int]) -> tuple[np.ndarray, SupportSurface]:
        blocks = [i for i in cloud.known_movable_ids if class_matches(cloud.classes[i], self.block_prefix)]
        if not blocks:
            raise CloudError(f"no {self.block_prefix}* objects in the scene (classes: {cloud.classes})")
        cols = np.array([_lookup(cloud, ids, i, "the packing goal needs it") for i in blocks])
        return cols, self.shelf_surface(cloud)

    def evaluate(self, boxes: np.ndarray, context: tuple[np.ndarray, SupportSurface]) -> TaskValues:
        cols, surf = context
        b = boxes[:, cols]
        dz = np.abs(b[:, :, 0, 2] - surf.z)
        xy = box_centres(b)[..., :2]
        if self.footprint:
            lo, hi = np.asarray(surf.xy_min) - self.xy_tol, np.asarray(surf.xy_max) + self.xy_tol
            inside = np.all((b[:, :, 0, :2] >= lo) & (b[:, :, 1, :2] <= hi), axis=-1)
        else:
            inside = surf.contains_xy(xy, self.margin)
        on = (dz < self.z_tol) & inside
        dist = np.minimum(np.hypot(surf.distance_xy(xy), dz), 1.0)
        off = ~on
        n_off = off.sum(axis=1)
        tie = 0.1 * np.where(n_off > 0, (dist * off).sum(axis=1) / np.maximum(n_off, 1), 0.0)
        return TaskValues(n_off + tie, n_off == 0, -dz.sum(axis=1))


TASKS: dict[str, type[TaskSpec]] = {
    t.env_id: t for t in (BlockStackingTask, ConstrainedPackingTask, TableBussingTask)
}


def make_task(env_id: str, **params: Any) -> TaskSpec:
    """The task spec registered for ``env_id`` with parameters overridden by ``params``."""
    if env_id not in TASKS:
        raise KeyError(f"no task spec for {env_id!r}; known: {sorted(TASKS)}")
    return TASKS[env_id](**params)


def task_for_scene(scene: Scene, **params: Any) -> TaskSpec:
    """The task spec of a scene's env with the scene's goal (stack order, reference plate) applied."""
    goal = scene.goal
    if scene.env_id == BlockStackingTask.env_id and "order" in goal:
        params.setdefault("order", list(goal["order"]))
    if scene.env_id == TableBussingTask.env_id and "reference" in goal:
        params.setdefault("reference_id", int(goal["reference"]))
    if scene.env_id == ConstrainedPackingTask.env_id and "shelf_height" in goal:
        params.setdefault("shelf_z", float(goal["shelf_height"]))
    return make_task(scene.env_id, **params)
