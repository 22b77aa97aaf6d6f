"""Constrained packing's goal on clouds: every block on the shelf board, whose height and extent are
estimated from the shelf's points (`spot_maniskill.surfaces`), with the env's tolerances."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from spot_maniskill.cloud import SHELF_ID, CloudError, SegmentedCloud
from spot_maniskill.planners.goal import GoalSpec, GoalValues, box_centres, class_matches, column_of
from spot_maniskill.surfaces import SupportSurface, SurfaceMemory
from spot_maniskill.tasks.constrained_packing.config import BLOCK_CLASS, ConstrainedPackingConfig

PACKING = ConstrainedPackingConfig()


@dataclass
class ConstrainedPackingGoal(GoalSpec):
    """Every object whose class starts with ``block_prefix`` must rest on the shelf surface.

    The surface (height, xy extent) is ``shelf_z``/``shelf_xy_min``/``shelf_xy_max`` if given, else
    estimated from the SHELF_ID points (`estimate_support_surface`: the most common height seen inside the
    shelf's outline) and remembered for clouds whose blocks hide the whole board (`SurfaceMemory`). A block is on
    the shelf when its bbox bottom is within ``z_tol`` of the surface and its bbox footprint lies inside
    the extent (see ``footprint``) — which also rules out blocks stacked on each other. h = number of blocks
    not on the shelf + a tie-breaker < 0.1 (their mean distance to the surface, capped at 1 m, × 0.1).
    Score = −Σ |bottom − surface z| (flush placements first).
    """

    block_prefix: str = BLOCK_CLASS
    shelf_z: float | None = None
    shelf_xy_min: tuple[float, float] | None = None
    shelf_xy_max: tuple[float, float] | None = None
    z_tol: float = PACKING.z_tolerance
    footprint: bool = True
    """Require the whole bbox footprint inside the surface extent (± ``xy_tol``), as the env's
    ``evaluate()`` does; False = only the bbox centre inside the extent shrunk by ``margin``."""
    xy_tol: float = PACKING.plan_xy_tolerance
    margin: float = 0.0
    board: SurfaceMemory = field(default_factory=SurfaceMemory, repr=False, compare=False)
    """The board as last seen: a goal that has seen the empty board keeps its height once blocks cover it."""

    def shelf_surface(self, cloud: SegmentedCloud) -> SupportSurface:
        if self.shelf_z is not None and self.shelf_xy_min is not None and self.shelf_xy_max is not None:
            return SupportSurface(self.shelf_z, tuple(self.shelf_xy_min), tuple(self.shelf_xy_max))
        shelf = cloud.object_points(SHELF_ID)
        if len(shelf) == 0:
            raise CloudError("no shelf points (id SHELF_ID=-2) and no shelf_z/shelf_xy_* given")
        est = self.board(shelf)
        return SupportSurface(
            est.z if self.shelf_z is None else self.shelf_z,
            est.xy_min if self.shelf_xy_min is None else tuple(self.shelf_xy_min),
            est.xy_max if self.shelf_xy_max is None else tuple(self.shelf_xy_max),
        )

    def prepare(self, cloud: SegmentedCloud, ids: list[int]) -> tuple[np.ndarray, SupportSurface]:
        blocks = [i for i in cloud.known_movable_ids if class_matches(cloud.classes[i], self.block_prefix)]
        if not blocks:
            raise CloudError(f"no {self.block_prefix}* objects in the scene (classes: {cloud.classes})")
        cols = np.array([column_of(cloud, ids, i, "the packing goal needs it") for i in blocks])
        return cols, self.shelf_surface(cloud)

    def evaluate(self, boxes: np.ndarray, context: tuple[np.ndarray, SupportSurface]) -> GoalValues:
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
        return GoalValues(n_off + tie, n_off == 0, -dz.sum(axis=1))


def make_goal(scene_goal: Mapping[str, Any] | None = None, **params: Any) -> ConstrainedPackingGoal:
    """The goal for a scene's ``goal`` dict. Its ``shelf_height`` is for judging only (the env's
    ``evaluate()``): the planner estimates the board from the shelf's points. ``params`` override fields."""
    return ConstrainedPackingGoal(**params)
