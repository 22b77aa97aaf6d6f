"""The planner's view of a task: heuristic, goal test and goal score computed from the segmented cloud.

Every goal works on axis-aligned bounding boxes of the objects' visible points, so the planner evaluates a
whole batch of children at once: ``GoalSpec.evaluate(boxes (B, M, 2, 3), context)`` returns heuristic
(B,), goal (B,) and score (B,) arrays. ``GoalSpec.prepare(cloud, ids)`` binds a goal to one scene (which
column is which object, static surfaces) and raises `CloudError` naming any object the goal needs that has
no points. ``heuristic(cloud)``, ``goal(cloud)`` and ``score(cloud)`` are the one-cloud conveniences (e.g.
to check rendered clouds). The concrete goals live with their tasks (``spot_maniskill.tasks.*.goal``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from spot_maniskill.cloud import CloudError, SegmentedCloud
from spot_maniskill.shapes import object_boxes


@dataclass(frozen=True)
class GoalValues:
    heuristic: np.ndarray
    goal: np.ndarray
    score: np.ndarray


def box_centres(boxes: np.ndarray) -> np.ndarray:
    """Bounding-box midpoints (..., 3) of boxes (..., 2, 3)."""
    return 0.5 * (boxes[..., 0, :] + boxes[..., 1, :])


def class_matches(name: str, kind: str) -> bool:
    """``plate`` matches ``plate``, ``plate_1``, ``plate2``."""
    return name == kind or name.startswith(kind)


def column_of(cloud: SegmentedCloud, ids: list[int], object_id: int, why: str) -> int:
    """The column of ``object_id`` in ``ids``; a `CloudError` naming it (and ``why``) if it has no points."""
    if object_id not in cloud.classes:
        raise CloudError(f"object id {object_id} is not in the scene (classes: {cloud.classes}); {why}")
    if object_id not in ids:
        raise CloudError(
            f"object {cloud.classes[object_id]}#{object_id} has no visible points (fully occluded?); {why}"
        )
    return ids.index(object_id)


@dataclass
class GoalSpec:
    """A task's heuristic/goal/score from points. Subclasses implement `prepare` and `evaluate`."""

    heuristic_kinds: ClassVar[tuple[str, ...]] = ()
    """Allowed values of a ``heuristic_kind`` field, where the goal has one (checked on construction)."""

    def __post_init__(self) -> None:
        kind = getattr(self, "heuristic_kind", None)
        if self.heuristic_kinds and kind not in self.heuristic_kinds:
            allowed = " or ".join(repr(k) for k in self.heuristic_kinds)
            raise ValueError(f"heuristic_kind must be {allowed}, got {kind!r}")

    def prepare(self, cloud: SegmentedCloud, ids: list[int]) -> Any:
        raise NotImplementedError

    def evaluate(self, boxes: np.ndarray, context: Any) -> GoalValues:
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
