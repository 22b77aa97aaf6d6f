"""One expansion's candidate children, as one batch: which objects may move, their proposed placements,
which placements are feasible, and each child's boxes and cost terms.

Per expansion: one object-suggester call (all objects), one batched placement call for every object
except the last-moved one, one anchor grid and pick ratio per object, batched drop ratios per object,
one batched deviation call for all children (none when the search scores deviations lazily), and one
batched heuristic/goal evaluation over the children's bounding boxes. Edge cost, as in SPOT's original
implementation:

    g_step = action_cost + w_c (pick + drop) + w_d deviation + w_p (1 - p_obj p_T)

Top-down feasibility (`Feasibility`, from `CollisionConfig`) drops placements instead of costing them:
lowered into, under or over another object (``max_overhang``), resting on a host whose class does not carry
them (``accepts``), or resting off their host's footprint or axis (``support_tolerance``). With any of
these on, the placement suggester is asked for 2k placements per object and the first k feasible ones are
kept, their probabilities renormalised; the pruned counts in `SearchStats` cover the first k proposals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spot_maniskill import se3
from spot_maniskill.cloud import SegmentedCloud
from spot_maniskill.planners.collision import (
    CollisionConfig,
    VoxelCollision,
    disc_host,
    lowered_over,
    lowered_under,
    off_centre,
    rests_on,
)
from spot_maniskill.planners.configs import PlannerConfig
from spot_maniskill.planners.goal import GoalSpec
from spot_maniskill.planners.interfaces import (
    Action,
    DeviationEstimator,
    ObjectSuggester,
    PlacementSuggester,
    Suggestions,
)
from spot_maniskill.planners.plan import SearchStats
from spot_maniskill.planners.search_state import Node, SearchProblem, SearchState
from spot_maniskill.shapes import corner_bounds


@dataclass
class Children:
    """A batch of B candidate children of one node: the moved column, the action's T, the moved object's
    new cumulative transform, every object's boxes, the cost terms and the goal's values."""

    cols: np.ndarray
    T: np.ndarray
    cum_moved: np.ndarray
    boxes: np.ndarray
    pick: np.ndarray
    drop: np.ndarray
    deviation: np.ndarray
    """NaN where the deviation is scored later (lazy A*)."""
    p_obj: np.ndarray
    p_T: np.ndarray
    h: np.ndarray = None
    goal: np.ndarray = None
    score: np.ndarray = None
    g_step: np.ndarray = None


@dataclass
class ObjectChildren:
    """The feasible children that move one object column ``j``."""

    j: int
    T: np.ndarray
    cum_moved: np.ndarray
    boxes: np.ndarray
    pick: float
    drop: np.ndarray
    p_obj: float
    p_T: np.ndarray


# --- objects -------------------------------------------------------------------------------------------
def object_probabilities(
    suggester: ObjectSuggester | None, cloud: SegmentedCloud, ids: list[int], use: bool
) -> dict[int, float]:
    """p(object) for every id in ``ids``: the suggester's (a dict, or an array over ``ids``), or uniform
    when ``use`` is off."""
    if not use:
        return {i: 1.0 / len(ids) for i in ids}
    probs = suggester.object_probabilities(cloud)
    if not isinstance(probs, dict):  # an array over cloud.movable_ids
        probs = dict(zip(ids, np.asarray(probs, dtype=float).reshape(-1).tolist(), strict=True))
    return probs


def prune_objects(cols: list[int], p: np.ndarray, ratio: float, M: int) -> list[int]:
    """The columns whose probability ``p`` is at least ``ratio`` / M, or the likeliest one if none is."""
    keep = [j for j, v in zip(cols, p, strict=True) if v >= ratio / M]
    return keep or [cols[int(p.argmax())]]


# --- placements ------------------------------------------------------------------------------------------
def as_suggestions(raw: list, n_objects: int) -> list[Suggestions]:
    """The placement suggester's answer as float arrays (T (k, 4, 4), p (k,)), one per asked object."""
    if len(raw) != n_objects:
        raise ValueError(f"placement suggester returned {len(raw)} results for {n_objects} objects")
    return [(np.asarray(T, dtype=float).reshape(-1, 4, 4), np.asarray(p, dtype=float)) for T, p in raw]


def draw_one(
    cols: list[int], sugg: list[Suggestions], rng: np.random.Generator
) -> tuple[list[int], list[Suggestions]] | None:
    """One placement drawn uniformly among all of them (random rollouts), as a one-object batch; None
    when there are none."""
    sizes = np.array([len(T) for T, _ in sugg])
    if sizes.sum() == 0:
        return None
    flat = int(rng.integers(sizes.sum()))
    o = int(np.searchsorted(np.cumsum(sizes), flat, side="right"))
    i = flat - int(np.cumsum(sizes)[o - 1] if o else 0)
    return [cols[o]], [(sugg[o][0][i : i + 1], sugg[o][1][i : i + 1])]


def moved_boxes(node: Node, corners0: np.ndarray, j: int, Ts: np.ndarray) -> np.ndarray:
    """Every object's boxes (B, M, 2, 3) after moving column ``j`` (initial corners ``corners0``, (8, 3))
    from ``node`` by each of ``Ts`` (B, 4, 4)."""
    corners = se3.apply(Ts, se3.apply(node.cum[j], corners0))  # (B, 8, 3)
    boxes = np.repeat(node.boxes[None], len(Ts), axis=0)
    boxes[:, j] = corner_bounds(corners)
    return boxes


# --- feasibility -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Feasibility:
    """Top-down placement feasibility of one search (`CollisionConfig.max_overhang`, ``accepts``,
    ``support_tolerance``; each None when off). ``radius`` (M,) are the objects' footprint half-widths as
    first seen, ``accepted`` the class rule per column pair."""

    k: int
    max_overhang: float | None
    overhang_gap: float
    accepted: np.ndarray | None
    support_tolerance: float | None
    radius: np.ndarray

    @classmethod
    def of(cls, config: PlannerConfig, collision: CollisionConfig, problem: SearchProblem) -> Feasibility:
        on = config.use_collision
        return cls(
            config.k,
            collision.max_overhang if on else None,
            collision.overhang_gap,
            problem.accepted if on else None,
            collision.support_tolerance if on else None,
            problem.radius0,
        )

    @property
    def active(self) -> bool:
        return (
            self.max_overhang is not None or self.accepted is not None or self.support_tolerance is not None
        )

    def verdicts(self, boxes: np.ndarray, j: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The host column (B,) that object ``j`` rests on in each arrangement ``boxes`` (B, M, 2, 3) (-1:
        none) and, per active check ("overhang", "class", "centred"), whether each placement passes it."""
        # with centred support, objects are round and the host is read from footprint discs
        if self.support_tolerance is None:
            host = rests_on(boxes, j)
        else:
            host = disc_host(boxes, self.radius, j)
        passes = {}
        if self.max_overhang is not None:
            passes["overhang"] = ~(
                lowered_under(boxes, j, self.max_overhang, self.overhang_gap)
                | lowered_over(boxes, j, self.overhang_gap, host)
            )
        if self.accepted is not None:
            passes["class"] = (host < 0) | self.accepted[np.maximum(host, 0), j]
        if self.support_tolerance is not None:
            passes["centred"] = ~off_centre(boxes, self.radius, j, host, self.support_tolerance)
        return host, passes

    def feasible(self, boxes: np.ndarray, j: int, stats: SearchStats) -> np.ndarray:
        """(B,) whether moving column ``j`` to each arrangement ``boxes`` (B, M, 2, 3) is feasible; counts
        the first k placements each check drops in ``stats``."""
        k = self.k
        _, passes = self.verdicts(boxes, j)
        ok = np.ones(len(boxes), dtype=bool)
        for rule, counter in (
            ("overhang", "overhang_pruned"),
            ("class", "host_pruned"),
            ("centred", "off_centre_pruned"),
        ):
            if rule in passes:
                setattr(stats, counter, getattr(stats, counter) + int((ok & ~passes[rule])[:k].sum()))
                ok &= passes[rule]
        return ok


# --- costs -----------------------------------------------------------------------------------------------
def step_costs(config: PlannerConfig, ch: Children) -> np.ndarray:
    """g_step (B,) of a batch; an unscored (NaN) deviation counts 0 for now."""
    w_c = config.w_collision if config.use_collision else 0.0
    w_d = config.w_deviation if config.use_deviation else 0.0
    return (
        config.action_cost
        + w_c * (ch.pick + ch.drop)
        + w_d * np.nan_to_num(ch.deviation, nan=0.0)
        + config.w_probability * (1 - ch.p_obj * ch.p_T)
    )


def predict_deviations(
    estimator: DeviationEstimator, cloud: SegmentedCloud, actions: list[Action], state: SearchState
) -> np.ndarray:
    """The estimator's deviations (B,) of ``actions`` applied to ``cloud``, counted and timed in ``state``."""
    with state.timed("deviation"):
        dev = np.asarray(estimator.deviations(cloud, actions), dtype=np.float64).reshape(len(actions))
        state.stats.deviation_calls += 1
        state.stats.deviations_scored += len(actions)
    return dev


# --- the generator ---------------------------------------------------------------------------------------
class CandidateGenerator:
    """Builds the candidate children of a node for one search (`generate`)."""

    def __init__(
        self,
        config: PlannerConfig,
        goal: GoalSpec,
        placement: PlacementSuggester,
        object_suggester: ObjectSuggester | None,
        deviation: DeviationEstimator,
        collision: VoxelCollision,
        state: SearchState,
    ) -> None:
        self.config, self.goal, self.collision, self.state = config, goal, collision, state
        self.placement, self.object_suggester, self.deviation = placement, object_suggester, deviation
        self.problem = state.problem
        self.feasibility = Feasibility.of(config, collision.config, self.problem)

    def generate(self, node: Node, rng: np.random.Generator, choose_one: bool = False) -> Children | None:
        """The children of ``node`` (None if it has none): every object but the last-moved one, k feasible
        placements each, or (``choose_one``) one placement drawn uniformly among all proposals."""
        cfg, pb = self.config, self.problem
        cols = [j for j in range(pb.M) if pb.ids[j] != node.moved]
        if node.depth >= cfg.depth_limit(pb.M) or not cols:
            return None
        pts = pb.points(node.cum)
        cloud = pb.with_points(pts)
        probs, cols = self.movable_objects(cloud, cols)
        sugg = self.propose(cloud, cols, rng, choose_one)
        if choose_one:
            drawn = draw_one(cols, sugg, rng)
            if drawn is None:
                return None
            cols, sugg = drawn
        parts = [
            self.object_children(node, pts, j, Ts, ps, probs) for j, (Ts, ps) in zip(cols, sugg, strict=True)
        ]
        parts = [p for p in parts if p is not None]
        if not parts:
            return None
        ch = self.batch(parts)
        ch.deviation = self.deviations(cloud, ch)
        self.evaluate(ch)
        return ch

    def movable_objects(self, cloud: SegmentedCloud, cols: list[int]) -> tuple[dict[int, float], list[int]]:
        """p(object) and the columns worth expanding (`PlannerConfig.object_prune_ratio`)."""
        cfg, ids = self.config, self.problem.ids
        with self.state.timed("object_suggester"):
            probs = object_probabilities(self.object_suggester, cloud, ids, cfg.use_object_suggester)
        if cfg.object_prune_ratio > 0 and cfg.use_object_suggester:
            p = np.array([probs.get(ids[j], 0.0) for j in cols])
            keep = prune_objects(cols, p, cfg.object_prune_ratio, self.problem.M)
            self.state.stats.objects_pruned += len(cols) - len(keep)
            cols = keep
        return probs, cols

    def propose(
        self, cloud: SegmentedCloud, cols: list[int], rng: np.random.Generator, choose_one: bool
    ) -> list[Suggestions]:
        """The placement suggester's proposals for ``cols``: 2k each when feasibility pruning will keep the
        first k feasible ones, else k (random rollouts draw from k proposals; a pruned draw ends the
        rollout)."""
        k = self.config.k
        n_ask = 2 * k if self.feasibility.active and not choose_one else k
        with self.state.timed("suggester"):
            raw = self.placement.suggest(cloud, [self.problem.ids[j] for j in cols], n_ask, rng)
        self.state.stats.suggester_calls += 1
        return as_suggestions(raw, len(cols))

    def object_children(
        self,
        node: Node,
        pts: np.ndarray,
        j: int,
        Ts: np.ndarray,
        ps: np.ndarray,
        probs: dict[int, float],
    ) -> ObjectChildren | None:
        """The feasible children moving column ``j`` of ``node`` (points ``pts``) by each of ``Ts``, with
        their collision ratios; None if there are none."""
        if len(Ts) == 0:
            return None
        pb, feas = self.problem, self.feasibility
        obj = pts[pb.index[j]]
        new = obj.astype(np.float64) @ Ts[:, :3, :3].transpose(0, 2, 1) + Ts[:, None, :3, 3]  # (k, P, 3)
        with self.state.timed("collision"):
            pick, drop = self.collision_ratios(pts, j, obj, new)
            boxes = moved_boxes(node, pb.corners0[j], j, Ts)
            if self.state.trace is not None:
                self.state.trace.append(self.trace_record(node, j, Ts, ps, boxes))
            if feas.active:
                keep = np.flatnonzero(feas.feasible(boxes, j, self.state.stats))[: self.config.k]
                Ts, ps, drop, boxes = Ts[keep], ps[keep], drop[keep], boxes[keep]
                ps = ps / max(ps.sum(), 1e-12)
        if len(Ts) == 0:
            return None
        p_obj = float(probs.get(pb.ids[j], 0.0))
        return ObjectChildren(j, Ts, Ts @ node.cum[j], boxes, pick, drop, p_obj, ps)

    def trace_record(self, node: Node, j: int, Ts: np.ndarray, ps: np.ndarray, boxes: np.ndarray) -> dict:
        """What one object's proposals at ``node`` became (`SearchState.trace`): each proposal's box centre,
        host column (disc footprints), probability and which feasibility checks it passes."""
        host, passes = self.feasibility.verdicts(boxes, j)
        if self.feasibility.support_tolerance is None:
            host = disc_host(boxes, self.problem.radius0, j)
        return {
            "centre": boxes[:, j].mean(axis=1),
            "node": node.id,
            "object": self.problem.ids[j],
            "column": j,
            "p": ps.copy(),
            "host": host,
            "passes": passes,
            "k": self.config.k,
            "T": Ts.copy(),
        }

    def collision_ratios(
        self, pts: np.ndarray, j: int, obj: np.ndarray, new: np.ndarray
    ) -> tuple[float, np.ndarray]:
        """Pick ratio of column ``j`` (points ``obj``) and drop ratios (B,) at its new points ``new``
        (B, P, 3), against the other movable objects of ``pts``; zeros when collision costs are off."""
        if not self.config.use_collision:
            return 0.0, np.zeros(len(new))
        grid = self.collision.anchor_grid(pts[self.problem.others(j)])
        return float(self.collision.ratio(obj, grid)), self.collision.ratio(new, grid)

    @staticmethod
    def batch(parts: list[ObjectChildren]) -> Children:
        """One batch of the per-object children, in order (deviations unset)."""
        n = [len(p.T) for p in parts]
        return Children(
            np.concatenate([np.full(b, p.j) for p, b in zip(parts, n, strict=True)]),
            np.concatenate([p.T for p in parts]),
            np.concatenate([p.cum_moved for p in parts]),
            np.concatenate([p.boxes for p in parts]),
            np.concatenate([np.full(b, p.pick) for p, b in zip(parts, n, strict=True)]),
            np.concatenate([p.drop for p in parts]),
            None,
            np.concatenate([np.full(b, p.p_obj) for p, b in zip(parts, n, strict=True)]),
            np.concatenate([p.p_T for p in parts]),
        )

    def deviations(self, cloud: SegmentedCloud, ch: Children) -> np.ndarray:
        """The batch's deviations: predicted now, NaN to score on first pop (lazy A*), or zeros when
        deviation costs are off."""
        B = len(ch.cols)
        if not self.config.use_deviation:
            return np.zeros(B)
        if self.state.lazy_deviation:
            return np.full(B, np.nan)
        ids = self.problem.ids
        actions = [(ids[j], T) for j, T in zip(ch.cols, ch.T, strict=True)]
        return predict_deviations(self.deviation, cloud, actions, self.state)

    def evaluate(self, ch: Children) -> None:
        """Fill in the batch's heuristic, goal flags, scores and step costs."""
        with self.state.timed("heuristic"):
            v = self.goal.evaluate(ch.boxes, self.problem.context)
        ch.h, ch.goal, ch.score = v.heuristic, v.goal, v.score
        ch.g_step = step_costs(self.config, ch)
