"""Block stacking's goal on clouds: stacks in the goal order, judged from the blocks' box centres with the
env's own tolerances (`config.BlockStackingConfig`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from spot_maniskill.cloud import CloudError, SegmentedCloud
from spot_maniskill.planners.goal import GoalSpec, GoalValues, box_centres, column_of
from spot_maniskill.tasks.block_stacking.config import BlockStackingConfig, goal_stacks

BLOCKS = BlockStackingConfig()


@dataclass
class BlockStackingGoal(GoalSpec):
    """SPOT's block-stacking heuristic: h counts blocks not yet in place, bottom-up; goal iff every block is in place.

    Each goal stack is judged on its own and the values add up. Block pose = bbox midpoint of its visible
    points. A stack's bottom block is in place if its centre is
    within ``z_tol`` of ``table_z + block_size / 2``; each block above is in place (only if the one below
    is) when its centre is ``block_size`` ± ``z_tol`` above and within ``xy_tol`` in xy of the one below.
    ``heuristic_kind="out_of_place"`` (the paper) stops there. ``"moves"`` (default) also counts a second
    move for an out-of-place block resting above a block that the goal puts below it, unless it sits
    right on its own goal support and that support is in place (then one move re-aligns it): it must
    leave before the blocks between can be stacked, and come back after. Still a lower bound on the moves
    left, and it makes unstacking moves visible progress instead of a plateau of equal h.
    Score (multi-goal selection) = −Σ xy distances of the blocks to their stack's bottom block's centre.
    """

    stacks: list[list[str]] = field(default_factory=lambda: [list(st) for st in BLOCKS.stacks])
    """Class names of each stack, top -> bottom."""
    table_z: float = 0.0
    block_size: float = BLOCKS.block_size
    z_tol: float = BLOCKS.z_tolerance
    xy_tol: float = BLOCKS.xy_tolerance
    heuristic_kind: str = "moves"
    """"moves" (blocks out of place + blocks that must leave first) or "out_of_place" (the paper)."""
    heuristic_kinds: ClassVar[tuple[str, ...]] = ("moves", "out_of_place")

    def prepare(self, cloud: SegmentedCloud, ids: list[int]) -> np.ndarray:
        cols = []
        for name in (c for stack in self.stacks for c in stack):
            cand = cloud.ids_of_class(name)
            if not cand:
                raise CloudError(f"no {name} in the scene (classes: {cloud.classes}); the goal needs it")
            cols.append(column_of(cloud, ids, cand[0], "the block-stacking goal needs it"))
        return np.array(cols)

    def evaluate(self, boxes: np.ndarray, context: np.ndarray) -> GoalValues:
        centres = box_centres(boxes[:, context])  # (B, n, 3): the stacks one after another, top -> bottom
        h, done, score = np.zeros(len(centres)), np.ones(len(centres), bool), np.zeros(len(centres))
        start = 0
        for stack in self.stacks:
            v = self._stack_values(centres[:, start : start + len(stack)])
            start += len(stack)
            h, done, score = h + v.heuristic, done & v.goal, score + v.score
        return GoalValues(h, done, score)

    def _stack_values(self, c: np.ndarray) -> GoalValues:
        """h, goal and score of one stack from its blocks' centres (B, n, 3), top -> bottom."""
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
        return GoalValues(h, ~out.any(axis=1), score)


def make_goal(scene_goal: Mapping[str, Any] | None = None, **params: Any) -> BlockStackingGoal:
    """The goal for a scene's ``goal`` dict (``order``: one stack's class names top -> bottom; ``stacks``:
    several); ``params`` override fields."""
    if scene_goal:
        params.setdefault("stacks", [list(st) for st in goal_stacks(scene_goal, BLOCKS.stacks)])
    return BlockStackingGoal(**params)
