"""What one planning call works on: its initial cloud read once (`SearchProblem`) and its growing tree,
counters and timers (`SearchState`).

A node's cloud is the initial cloud with each movable object moved by its cumulative world-frame 4x4
(`Node.cum`, M x 4 x 4). Each object is tracked by the corners of its yaw-aligned box, which stay exact
under the planner's rigid transforms and do not depend on which faces the cameras saw (see
`spot_maniskill.shapes`).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from spot_maniskill import se3
from spot_maniskill.cloud import SegmentedCloud
from spot_maniskill.planners.goal import GoalSpec
from spot_maniskill.planners.plan import SearchStats
from spot_maniskill.shapes import corner_bounds, object_corners

TIMERS = ("suggester", "object_suggester", "deviation", "collision", "heuristic", "reachability")
"""The parts of a search whose seconds `SearchStats.timing` reports (plus "overhead", the rest)."""


@dataclass(eq=False)
class Node:
    id: int
    parent: int | None
    depth: int
    moved: int | None
    """Object id moved by the action that produced this node (None at the root)."""
    T: np.ndarray
    cum: np.ndarray
    boxes: np.ndarray
    g: float
    h: float
    goal: bool
    score: float
    costs: dict[str, float] = field(default_factory=dict)
    key: tuple | None = None
    pending_deviation: bool = False
    """Lazy A*: g does not include the deviation cost yet (scored when first popped)."""
    expanded: bool = False
    in_plan: bool = False
    children: list[int] = field(default_factory=list)
    reachable: bool | None = None
    """Whether the robot can carry out the action that produced this node (`Planner.reachability`), once a
    goal path through it was checked; None: not checked."""

    h_weight: float = 1.0

    @property
    def f(self) -> float:
        return self.g + self.h_weight * self.h


class SearchProblem:
    """The initial cloud of one search and what the search reads from it once: the visible movable ids,
    each object's point indices, box corners, boxes, centres and footprint radii, the class-rule matrix
    and the goal's context. Nothing here changes during the search."""

    def __init__(
        self, cloud: SegmentedCloud, goal: GoalSpec, accepts: frozenset[tuple[str, str]] | None
    ) -> None:
        cloud.require_nonempty()
        self.cloud = cloud
        self.ids: list[int] = cloud.movable_ids
        self.M = len(self.ids)
        self.accepted = accepted_matrix(cloud, self.ids, accepts)
        self.context: Any = goal.prepare(cloud, self.ids)
        self.index = [np.flatnonzero(cloud.object_ids == i) for i in self.ids]
        self.movable = np.flatnonzero(cloud.object_ids >= 0)
        self.corners0 = object_corners(cloud, self.ids)
        self.boxes0 = corner_bounds(self.corners0)
        self.centre0 = 0.5 * (self.boxes0[:, 0] + self.boxes0[:, 1])
        self.radius0 = 0.25 * (self.boxes0[:, 1, :2] - self.boxes0[:, 0, :2]).sum(-1)  # footprint half-width

    def points(self, cum: np.ndarray) -> np.ndarray:
        """The initial points with each object moved by its cumulative transform ``cum`` (M, 4, 4)."""
        pts = self.cloud.points.copy()
        for j in range(self.M):
            if not np.array_equal(cum[j], np.eye(4)):
                pts[self.index[j]] = se3.apply(cum[j], self.cloud.points[self.index[j]])
        return pts

    def with_points(self, points: np.ndarray) -> SegmentedCloud:
        """A cloud of ``points`` with the initial cloud's object ids and classes."""
        return SegmentedCloud(points, self.cloud.object_ids, self.cloud.classes)

    def others(self, j: int) -> np.ndarray:
        """Indices of the movable points of every object but column ``j``."""
        return self.movable[self.cloud.object_ids[self.movable] != self.ids[j]]

    def keys(self, cols: np.ndarray, cum: np.ndarray, dup_xy: float, dup_angle: float) -> np.ndarray:
        """Quantised pose (B, 5) of objects ``cols`` (B,) under cumulative transforms (B, 4, 4): the initial
        box centre moved by the transform (in units of ``dup_xy``), yaw and tilt (in units of ``dup_angle``)."""
        c = self.centre0[cols]
        pos = (cum[:, :3, :3] @ c[:, :, None])[:, :, 0] + cum[:, :3, 3]
        q = np.round(pos / dup_xy)
        n_yaw = max(int(round(2 * np.pi / dup_angle)), 1)
        yaw = np.round(se3.wrap_angle(se3.yaw_of(cum)) / dup_angle) % n_yaw
        tilt = np.round(np.arccos(np.clip(cum[:, 2, 2], -1, 1)) / dup_angle)
        return np.concatenate([q, yaw[:, None], tilt[:, None]], axis=1).astype(np.int64)


def accepted_matrix(
    cloud: SegmentedCloud, ids: list[int], accepts: frozenset[tuple[str, str]] | None
) -> np.ndarray | None:
    """accepted[h, j]: object column h may carry column j (`CollisionConfig.accepts`); None when the rule
    is off."""
    if accepts is None:
        return None
    classes = [cloud.classes.get(i, "") for i in ids]
    return np.array([[(a, b) in accepts for b in classes] for a in classes])


class SearchState:
    """The mutable side of one search: its nodes (ids are list positions), the cheapest g seen per
    arrangement key, the statistics, the seconds per timer and the weight of h in f."""

    def __init__(self, problem: SearchProblem, h_weight: float, lazy_deviation: bool) -> None:
        self.problem = problem
        self.nodes: list[Node] = []
        self.best_g: dict[tuple, float] = {}
        self.stats = SearchStats()
        self.timing = dict.fromkeys(TIMERS, 0.0)
        self.h_weight = h_weight
        self.lazy_deviation = lazy_deviation
        self.trace: list[dict] | None = None
        """Set to a list to record every object's proposals at every expansion
        (`CandidateGenerator.trace_record`), for failure analysis; None (off) in planning."""
        """Children are pushed without their deviation cost, which is scored when first popped."""

    @contextmanager
    def timed(self, name: str) -> Iterator[None]:
        """Add the seconds spent in the block to timer ``name``."""
        t = time.perf_counter()
        try:
            yield
        finally:
            self.timing[name] += time.perf_counter() - t

    def add(self, node: Node) -> Node:
        """Register ``node`` (its id must be the next list position)."""
        self.nodes.append(node)
        return node

    def node_points(self, node: Node) -> np.ndarray:
        return self.problem.points(node.cum)

    def node_cloud(self, node: Node) -> SegmentedCloud:
        return self.problem.with_points(self.node_points(node))
