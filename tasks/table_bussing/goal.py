"""Table bussing's goal on clouds: every dish on the reference plate, judged from the boxes of the visible
points with the env's own tolerances (`config.TableBussingConfig`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from spot_maniskill.cloud import CloudError, SegmentedCloud
from spot_maniskill.planners.goal import GoalSpec, GoalValues, box_centres, class_matches, column_of
from spot_maniskill.tasks.table_bussing.config import TableBussingConfig
from spot_maniskill.tasks.table_bussing.rules import ACCEPTS, Accepts

BUSSING = TableBussingConfig()


@dataclass
class TableBussingGoal(GoalSpec):
    """SPOT's table-bussing goal with bbox centres everywhere (heuristic and goal alike).

    Reference = ``reference_id`` if given, else the lowest-id plate (else the lowest-id bowl).
    ``heuristic_kind="distance"`` (the paper): h = Σ xy distances of the other plates/bowls/cups to the
    reference centre (continuous, metres). ``"moves"`` (default): h counts moves, like the block-stacking
    heuristic — objects not yet on the reference (outside tolerance or not above it); if the reference
    is not on the table, one for it and two for each object on it (each leaves before the reference can
    move and comes back); with ``rule_blockers``, the moves the stacking rule adds (`_rule_moves`: a cup on
    the reference while a plate or bowl is not leaves and comes back; a cup in a bowl off the reference
    leaves it before the bowl can move and joins the tower after it); plus a tie-breaker < 0.1 (mean distance, capped at 1 m, × 0.1). A lower bound on the
    moves left under the stacking rule, exact for a single tower with the reference in it. A move
    costs about 1 in SPOT's g, while it shortens the distance sum by only 0.1-0.3 m, so the distance
    heuristic leaves A* close to uniform-cost search.
    Goal iff every plate and bowl is within ``stack_tol`` and every cup within ``cup_tol`` of it (with a
    bowl reference cups use ``stack_tol``). h > 0 at most goal states: the goal test is `goal`, never h == 0.
    Other classes are ignored. Score = −h.
    """

    reference_id: int | None = None
    stack_tol: float = BUSSING.xy_tolerance["plate"]
    cup_tol: float = BUSSING.xy_tolerance["cup"]
    kinds: tuple[str, ...] = ("plate", "bowl", "cup")
    table_z: float = 0.0
    table_tol: float = BUSSING.table_tolerance + BUSSING.cloud_table_margin
    """The reference counts as on the table when its lowest point is within this of the table top."""
    min_rise: float = -0.001
    """An object counts as on the reference when its lowest point is at least this above the reference's
    (both lowest *visible* points: a bowl nested in the plate shows its lowest point only ~2 mm above
    the plate's rim edge, its foot hidden inside; a 3 mm minimum would rule every such state out of the goal)."""
    heuristic_kind: str = "moves"
    """"moves" (objects still to move, in move units) or "distance" (the paper's Σ xy distances)."""
    rule_blockers: bool = True
    """"moves": count the moves the stacking rule adds (dishes blocking others that must go above them)."""
    accepts: Accepts = ACCEPTS
    """The stacking rule ``rule_blockers`` reads: (lower class, upper class) pairs."""
    heuristic_kinds: ClassVar[tuple[str, ...]] = ("moves", "distance")

    def prepare(
        self, cloud: SegmentedCloud, ids: list[int]
    ) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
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
        rcol = column_of(cloud, ids, ref, "it is the table-bussing reference")
        cols, tols, kinds = [], [], []
        for i in known:
            if i == ref or kind[i] is None:
                continue
            cols.append(column_of(cloud, ids, i, why))
            tols.append(self.cup_tol if kind[i] == "cup" and kind[ref] == "plate" else self.stack_tol)
            kinds.append(kind[i])
        above = _above(self.accepts, self.kinds)
        # blocks[a, b]: object b may not go anywhere above object a
        blocks = np.array([[b not in above[a] for b in kinds] for a in kinds], dtype=bool).reshape(
            len(kinds), -1
        )
        return rcol, np.array(cols, dtype=int), np.array(tols), blocks

    def evaluate(self, boxes: np.ndarray, context: tuple) -> GoalValues:
        rcol, cols, tols, blocks = context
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
            on = (d < tols) & above_each
            # a reference off the table moves once, and whatever is on it leaves first and comes back
            buried = ~ref_on_table * (1 + 2 * on.sum(axis=1))
            h = (~on).sum(axis=1) + buried + 0.1 * np.minimum(dist / max(len(cols), 1), 1.0)
            if self.rule_blockers and blocks.any():
                h = h + self._rule_moves(c[:, cols], bottoms[:, cols], on, ref_on_table, blocks)
        return GoalValues(h, goal, -dist)

    def _rule_moves(
        self,
        centres: np.ndarray,
        bottoms: np.ndarray,
        on: np.ndarray,
        ref_on_table: np.ndarray,
        blocks: np.ndarray,
    ) -> np.ndarray:
        """Moves the stacking rule adds (``blocks[a, b]``: b may not go anywhere above a): two for an object
        on the reference that blocks one still to come (it leaves and comes back), one for an object off the
        reference resting above one it blocks (it leaves that pile first and joins the tower after it).
        ``centres`` (B, n, 2) and ``bottoms`` (B, n) are the other objects' box centres and bottoms."""
        off = ~on
        blocking = on & (off.astype(np.int64) @ blocks.T.astype(np.int64) > 0) & ref_on_table[:, None]
        over = (np.linalg.norm(centres[:, :, None] - centres[:, None, :], axis=3) < self.stack_tol) & (
            bottoms[:, :, None] > bottoms[:, None, :] + 0.005
        )  # over[x, j]: x rests above j
        resting = (over & blocks[None] & off[:, :, None] & off[:, None, :]).any(axis=2)
        return 2 * blocking.sum(axis=1) + resting.sum(axis=1)


def _above(accepts: Accepts, kinds: tuple[str, ...]) -> dict[str, set[str]]:
    """For each class, the classes that may end up anywhere above it in a tower (closure of ``accepts``)."""
    above = {k: {u for lo, u in accepts if lo == k} for k in kinds}
    changed = True
    while changed:
        changed = False
        for k in kinds:
            more = set().union(*(above.get(u, set()) for u in above[k])) - above[k]
            if more:
                above[k] |= more
                changed = True
    return above


def make_goal(scene_goal: Mapping[str, Any] | None = None, **params: Any) -> TableBussingGoal:
    """The goal for a scene's ``goal`` dict (``reference``: the plate's id); ``params`` override fields."""
    if scene_goal and "reference" in scene_goal:
        params.setdefault("reference_id", int(scene_goal["reference"]))
    return TableBussingGoal(**params)
