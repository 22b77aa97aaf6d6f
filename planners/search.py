"""SPOT search over per-object point-cloud transformations (A*, beam width 1, random rollouts).

A state is the initial segmented cloud plus one cumulative world-frame 4x4 per visible movable object
(M x 4 x 4); a child applies one action's T to one object (new cumulative = T @ old). The search never
re-observes: every node's cloud is the initial cloud with its objects moved.

Per expansion: one object-suggester call (all objects), one batched placement call for every object
except the last-moved one, one anchor grid and pick ratio per object, batched drop ratios per object,
one batched deviation call for all children (or, lazily, one per popped child), and one batched heuristic/goal evaluation over the
children's bounding boxes. Edge cost (reference §1.2):

    g_step = action_cost + w_c (pick + drop) + w_d deviation + w_p (1 - p_obj p_T)

A* variants (`PlannerConfig`): ``lazy_deviation`` (default) pushes children without the deviation term
and scores a child with the MDE only when it first reaches the front of the open list, re-queueing it if
its f grew; f = g + w c h with ``heuristic_weight`` w (> 1: weighted A*) and ``move_cost`` c, the
cost of one unit of h (None: the cheapest step cost among the root's children).

Baselines: ``beam`` keeps only the best child of each expansion (by h, or by f for ``greedy``) and
stops at the first goal or a dead end; ``random_rollouts`` picks one child uniformly among all the
candidates of a node (every object except the last-moved one, k each), rolls out to a goal or the
depth limit, and restarts from the root until the expansion budget is spent.

Duplicate detection (on by default, not in the reference): each object's pose is summarised by its
initial bbox centre moved by the cumulative transform (quantised to ``dup_xy``) plus yaw and tilt
(quantised to ``dup_angle``); a child whose arrangement was already reached at equal or lower g is
dropped, and a popped node superseded by a cheaper copy is skipped. Poses straddling a quantisation
boundary are not recognised as duplicates.
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass, field

import numpy as np

from spot_maniskill import se3
from spot_maniskill.cloud import SegmentedCloud
from spot_maniskill.planners.collision import VoxelCollision, disc_host, lowered_under, off_centre, rests_on
from spot_maniskill.planners.configs import PlannerConfig
from spot_maniskill.planners.goal import GoalSpec
from spot_maniskill.planners.interfaces import DeviationEstimator, ObjectSuggester, PlacementSuggester
from spot_maniskill.planners.plan import Plan, PlanStep, SearchStats
from spot_maniskill.shapes import corner_bounds, object_corners

TIMERS = ("suggester", "object_suggester", "deviation", "collision", "heuristic")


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

    h_weight: float = 1.0

    @property
    def f(self) -> float:
        return self.g + self.h_weight * self.h


@dataclass
class _Children:
    """A batch of candidate children of one node (B of them)."""

    cols: np.ndarray
    T: np.ndarray
    cum_moved: np.ndarray
    boxes: np.ndarray
    pick: np.ndarray
    drop: np.ndarray
    deviation: np.ndarray
    p_obj: np.ndarray
    p_T: np.ndarray
    h: np.ndarray = None
    goal: np.ndarray = None
    score: np.ndarray = None
    g_step: np.ndarray = None


class Planner:
    """Plans with one `PlannerConfig`, goal and set of suggesters; `plan(cloud)` returns a `Plan`.
    ``task_name`` (e.g. the env id) is recorded in the plans."""

    def __init__(
        self,
        goal: GoalSpec,
        config: PlannerConfig,
        placement: PlacementSuggester,
        object_suggester: ObjectSuggester,
        deviation: DeviationEstimator,
        name: str = "custom",
        task_name: str = "",
    ) -> None:
        if config.strategy not in ("astar", "beam", "random_rollouts"):
            raise ValueError(f"unknown strategy {config.strategy!r}")
        self.task, self.config, self.name, self.task_name = goal, config, name, task_name
        self.placement, self.object_suggester, self.deviation = placement, object_suggester, deviation
        self.collision = VoxelCollision(config.collision)
        self.k = config.k

    # --- setup ---------------------------------------------------------------------------------------
    def _setup(self, cloud: SegmentedCloud) -> None:
        cloud.require_nonempty()
        self.cloud = cloud
        self.ids = cloud.movable_ids
        self.M = len(self.ids)
        accepts = self.collision.config.accepts
        classes = [cloud.classes.get(i, "") for i in self.ids]
        # accepted[h, j]: object column h may carry column j (`CollisionConfig.accepts`)
        self.accepted = (
            None if accepts is None else np.array([[(a, b) in accepts for b in classes] for a in classes])
        )
        self.context = self.task.prepare(cloud, self.ids)
        self.index = [np.flatnonzero(cloud.object_ids == i) for i in self.ids]
        self.movable = np.flatnonzero(cloud.object_ids >= 0)
        # Each object is tracked by the corners of its yaw-aligned box: exact under the planner's rigid
        # transforms and unbiased by which faces the cameras saw (see `spot_maniskill.shapes`).
        self.corners0 = object_corners(cloud, self.ids)
        self.boxes0 = corner_bounds(self.corners0)
        self.centre0 = 0.5 * (self.boxes0[:, 0] + self.boxes0[:, 1])
        self.radius0 = 0.25 * (self.boxes0[:, 1, :2] - self.boxes0[:, 0, :2]).sum(-1)  # footprint half-width
        self.timing = dict.fromkeys(TIMERS, 0.0)
        self.stats = SearchStats()
        self.nodes: list[Node] = []
        self.best_g: dict[tuple, float] = {}
        self._lazy = self.config.lazy_deviation and self.config.strategy == "astar"
        self.h_weight = self.config.heuristic_weight * (self.config.move_cost or 1.0)

    def _keys(self, cols: np.ndarray, cum: np.ndarray) -> np.ndarray:
        """Quantised pose (B, 5) of objects ``cols`` (B,) under cumulative transforms (B, 4, 4)."""
        c = self.centre0[cols]
        pos = (cum[:, :3, :3] @ c[:, :, None])[:, :, 0] + cum[:, :3, 3]
        q = np.round(pos / self.config.dup_xy)
        n_yaw = max(int(round(2 * np.pi / self.config.dup_angle)), 1)
        yaw = np.round(se3.wrap_angle(se3.yaw_of(cum)) / self.config.dup_angle) % n_yaw
        tilt = np.round(np.arccos(np.clip(cum[:, 2, 2], -1, 1)) / self.config.dup_angle)
        return np.concatenate([q, yaw[:, None], tilt[:, None]], axis=1).astype(np.int64)

    def _root(self) -> Node:
        cum = se3.identity((self.M,))
        t = time.perf_counter()
        v = self.task.evaluate(self.boxes0[None], self.context)
        self.timing["heuristic"] += time.perf_counter() - t
        key = tuple(map(tuple, self._keys(np.arange(self.M), cum)))
        root = Node(
            0,
            None,
            0,
            None,
            np.eye(4),
            cum,
            self.boxes0,
            0.0,
            float(v.heuristic[0]),
            bool(v.goal[0]),
            float(v.score[0]),
            key=key,
            h_weight=self.h_weight,
        )
        self.nodes.append(root)
        self.best_g[key] = 0.0
        self.stats.generated = 1
        return root

    def node_points(self, node: Node) -> np.ndarray:
        pts = self.cloud.points.copy()
        for j in range(self.M):
            if not np.array_equal(node.cum[j], np.eye(4)):
                pts[self.index[j]] = se3.apply(node.cum[j], self.cloud.points[self.index[j]])
        return pts

    def node_cloud(self, node: Node) -> SegmentedCloud:
        return SegmentedCloud(self.node_points(node), self.cloud.object_ids, self.cloud.classes)

    # --- expansion -----------------------------------------------------------------------------------
    def _candidates(self, node: Node, rng: np.random.Generator, choose_one: bool) -> _Children | None:
        cfg, tm = self.config, self.timing
        cols = [j for j in range(self.M) if self.ids[j] != node.moved]
        if node.depth >= cfg.max_depth or not cols:
            return None
        pts = self.node_points(node)
        cloud = SegmentedCloud(pts, self.cloud.object_ids, self.cloud.classes)
        t = time.perf_counter()
        if cfg.use_object_suggester:
            probs = self.object_suggester.object_probabilities(cloud)
            if not isinstance(probs, dict):  # an array over cloud.movable_ids
                probs = dict(zip(self.ids, np.asarray(probs, dtype=float).reshape(-1).tolist(), strict=True))
        else:
            probs = {i: 1.0 / self.M for i in self.ids}
        tm["object_suggester"] += time.perf_counter() - t
        if cfg.object_prune_ratio > 0 and cfg.use_object_suggester:
            p = np.array([probs.get(self.ids[j], 0.0) for j in cols])
            keep = [j for j, v in zip(cols, p, strict=True) if v >= cfg.object_prune_ratio / self.M]
            keep = keep or [cols[int(p.argmax())]]
            self.stats.objects_pruned += len(cols) - len(keep)
            cols = keep
        t = time.perf_counter()
        # with top-down feasibility pruning, ask for twice as many and keep the first k feasible ones
        # (random rollouts draw from the k proposals as usual; a pruned draw ends the rollout)
        ccfg = self.collision.config
        limit = ccfg.max_overhang if cfg.use_collision else None
        accepted = self.accepted if cfg.use_collision else None
        centring = ccfg.support_tolerance if cfg.use_collision else None
        feasibility = limit is not None or accepted is not None or centring is not None
        n_ask = 2 * self.k if feasibility and not choose_one else self.k
        sugg = self.placement.suggest(cloud, [self.ids[j] for j in cols], n_ask, rng)
        tm["suggester"] += time.perf_counter() - t
        self.stats.suggester_calls += 1
        if len(sugg) != len(cols):
            raise ValueError(f"placement suggester returned {len(sugg)} results for {len(cols)} objects")
        sugg = [(np.asarray(T, dtype=float).reshape(-1, 4, 4), np.asarray(p, dtype=float)) for T, p in sugg]
        if choose_one:  # random rollouts: one child uniform among all candidates
            sizes = np.array([len(T) for T, _ in sugg])
            if sizes.sum() == 0:
                return None
            flat = int(rng.integers(sizes.sum()))
            o = int(np.searchsorted(np.cumsum(sizes), flat, side="right"))
            i = flat - int(np.cumsum(sizes)[o - 1] if o else 0)
            cols, sugg = [cols[o]], [(sugg[o][0][i : i + 1], sugg[o][1][i : i + 1])]
        names = ("cols", "T", "cum", "boxes", "pick", "drop", "pobj", "pT")
        out: dict[str, list[np.ndarray]] = {k: [] for k in names}
        for j, (Ts, ps) in zip(cols, sugg, strict=True):
            if len(Ts) == 0:
                continue
            obj = pts[self.index[j]]
            new = obj.astype(np.float64) @ Ts[:, :3, :3].transpose(0, 2, 1) + Ts[:, None, :3, 3]  # (k, P, 3)
            t = time.perf_counter()
            if cfg.use_collision:
                others = self.movable[self.cloud.object_ids[self.movable] != self.ids[j]]
                grid = self.collision.anchor_grid(pts[others])
                pick = float(self.collision.ratio(obj, grid))
                drop = self.collision.ratio(new, grid)
            else:
                pick, drop = 0.0, np.zeros(len(Ts))
            corners = se3.apply(Ts, se3.apply(node.cum[j], self.corners0[j]))  # (k, 8, 3)
            boxes = np.repeat(node.boxes[None], len(Ts), axis=0)
            boxes[:, j] = corner_bounds(corners)
            if feasibility:
                ok = np.ones(len(Ts), dtype=bool)
                if limit is not None:
                    ok &= ~lowered_under(boxes, j, limit, ccfg.overhang_gap)
                    self.stats.overhang_pruned += int((~ok[: self.k]).sum())
                # with centred support, objects are round and the host is read from footprint discs
                host = rests_on(boxes, j) if centring is None else disc_host(boxes, self.radius0, j)
                if accepted is not None:
                    fits = (host < 0) | accepted[host, j]
                    self.stats.host_pruned += int((ok & ~fits)[: self.k].sum())
                    ok &= fits
                if centring is not None:
                    centred = ~off_centre(boxes, self.radius0, j, host, centring)
                    self.stats.off_centre_pruned += int((ok & ~centred)[: self.k].sum())
                    ok &= centred
                keep = np.flatnonzero(ok)[: self.k]
                Ts, ps, drop, boxes = Ts[keep], ps[keep], drop[keep], boxes[keep]
                ps = ps / max(ps.sum(), 1e-12)
            tm["collision"] += time.perf_counter() - t
            if len(Ts) == 0:
                continue
            out["cols"].append(np.full(len(Ts), j))
            out["T"].append(Ts)
            out["cum"].append(Ts @ node.cum[j])
            out["boxes"].append(boxes)
            out["pick"].append(np.full(len(Ts), pick))
            out["drop"].append(drop)
            out["pobj"].append(np.full(len(Ts), float(probs.get(self.ids[j], 0.0))))
            out["pT"].append(ps)
        if not out["cols"]:
            return None
        cat = {k: np.concatenate(v) for k, v in out.items()}
        B = len(cat["cols"])
        if cfg.use_deviation and self._lazy:
            dev = np.full(B, np.nan)  # scored on first pop (`_score_deviation`)
        elif cfg.use_deviation:
            dev = self._deviations(
                cloud, [(self.ids[j], T) for j, T in zip(cat["cols"], cat["T"], strict=True)]
            )
        else:
            dev = np.zeros(B)
        ch = _Children(
            cat["cols"],
            cat["T"],
            cat["cum"],
            cat["boxes"],
            cat["pick"],
            cat["drop"],
            dev,
            cat["pobj"],
            cat["pT"],
        )
        t = time.perf_counter()
        v = self.task.evaluate(ch.boxes, self.context)
        tm["heuristic"] += time.perf_counter() - t
        ch.h, ch.goal, ch.score = v.heuristic, v.goal, v.score
        w_c = cfg.w_collision if cfg.use_collision else 0.0
        w_d = cfg.w_deviation if cfg.use_deviation else 0.0
        ch.g_step = (
            cfg.action_cost
            + w_c * (ch.pick + ch.drop)
            + w_d * np.nan_to_num(dev, nan=0.0)
            + cfg.w_probability * (1 - ch.p_obj * ch.p_T)
        )
        return ch

    def _deviations(self, cloud: SegmentedCloud, actions: list[tuple[int, np.ndarray]]) -> np.ndarray:
        t = time.perf_counter()
        dev = np.asarray(self.deviation.deviations(cloud, actions), dtype=np.float64).reshape(len(actions))
        self.stats.deviation_calls += 1
        self.stats.deviations_scored += len(actions)
        self.timing["deviation"] += time.perf_counter() - t
        return dev

    def _score_deviation(self, node: Node) -> None:
        """Lazy A*: add the MDE's deviation cost of the action that produced ``node`` to its g."""
        parent = self.nodes[node.parent]
        dev = float(self._deviations(self.node_cloud(parent), [(int(node.moved), node.T)])[0])
        add = self.config.w_deviation * dev
        if node.key is not None and self.best_g.get(node.key) == node.g:
            self.best_g[node.key] = node.g + add
        node.g += add
        node.pending_deviation = False
        node.costs["deviation"] = dev
        node.costs["deviation_cost"] = add
        node.costs["g_step"] += add

    def expand(self, node: Node, rng: np.random.Generator, choose_one: bool = False) -> list[Node]:
        """Create (and register) the children of ``node``; duplicates are dropped when enabled."""
        cfg = self.config
        node.expanded = True
        ch = self._candidates(node, rng, choose_one)
        if ch is None:
            return []
        if node.parent is None and cfg.move_cost is None and len(ch.g_step):
            # measured move cost: the cheapest root step, its deviation scored now if lazy
            b = int(np.argmin(ch.g_step))
            if np.isnan(ch.deviation[b]):
                dev = float(
                    self._deviations(self.node_cloud(node), [(self.ids[int(ch.cols[b])], ch.T[b])])[0]
                )
                ch.deviation[b] = dev
                ch.g_step[b] += cfg.w_deviation * dev
            self.stats.move_cost = max(float(ch.g_step[b]), cfg.action_cost)
            self.h_weight = cfg.heuristic_weight * self.stats.move_cost
        dedup = cfg.duplicate_detection and cfg.strategy != "random_rollouts"
        keys = self._keys(ch.cols, ch.cum_moved) if dedup else None
        w_c = cfg.w_collision if cfg.use_collision else 0.0
        w_d = cfg.w_deviation if cfg.use_deviation else 0.0
        kids = []
        for b in range(len(ch.cols)):
            j = int(ch.cols[b])
            g = node.g + float(ch.g_step[b])
            key = None
            if dedup:
                key = list(node.key)
                key[j] = tuple(keys[b])
                key = tuple(key)
                if key in self.best_g and self.best_g[key] <= g + 1e-12:
                    self.stats.duplicates_pruned += 1
                    continue
                self.best_g[key] = g
            cum = node.cum.copy()
            cum[j] = ch.cum_moved[b]
            costs = {
                "action": cfg.action_cost,
                "collision_pick": float(ch.pick[b]),
                "collision_drop": float(ch.drop[b]),
                "deviation": float(ch.deviation[b]),
                "p_object": float(ch.p_obj[b]),
                "p_placement": float(ch.p_T[b]),
                "collision_cost": w_c * float(ch.pick[b] + ch.drop[b]),
                "deviation_cost": w_d * float(ch.deviation[b]),
                "probability_cost": cfg.w_probability * float(1 - ch.p_obj[b] * ch.p_T[b]),
                "g_step": float(ch.g_step[b]),
            }
            kid = Node(
                len(self.nodes),
                node.id,
                node.depth + 1,
                self.ids[j],
                ch.T[b],
                cum,
                ch.boxes[b],
                g,
                float(ch.h[b]),
                bool(ch.goal[b]),
                float(ch.score[b]),
                costs,
                key,
                pending_deviation=bool(np.isnan(ch.deviation[b])),
                h_weight=self.h_weight,
            )
            self.nodes.append(kid)
            node.children.append(kid.id)
            kids.append(kid)
        self.stats.generated += len(kids)
        return kids

    # --- strategies ----------------------------------------------------------------------------------
    def _astar(self, root: Node, rng: np.random.Generator) -> list[Node]:
        cfg, st = self.config, self.stats
        open_list = [(root.f, root.h, root.id)]
        goals: list[Node] = []
        while True:
            if not open_list:
                st.reason = "open_list_empty"
                break
            if st.expanded >= cfg.max_expansions:
                st.reason = "budget"
                break
            _, _, nid = heapq.heappop(open_list)
            node = self.nodes[nid]
            if node.key is not None and cfg.duplicate_detection and node.g > self.best_g[node.key] + 1e-12:
                st.stale_skipped += 1
                continue
            if node.pending_deviation:
                self._score_deviation(node)
                if open_list and node.f > open_list[0][0] + 1e-12:
                    heapq.heappush(open_list, (node.f, node.h, node.id))
                    continue
            st.expanded += 1
            if node.goal:  # goal test at pop; a popped goal counts as an expansion (reference)
                node.expanded = True
                goals.append(node)
                if len(goals) >= cfg.max_goals:
                    st.reason = "max_goals"
                    break
                continue
            for kid in self.expand(node, rng):
                heapq.heappush(open_list, (kid.f, kid.h, kid.id))
        return goals

    def _beam(self, root: Node, rng: np.random.Generator) -> list[Node]:
        cfg, st = self.config, self.stats
        node = root
        while True:
            if st.expanded >= cfg.max_expansions:
                st.reason = "budget"
                return []
            st.expanded += 1
            if node.goal:
                node.expanded = True
                st.reason = "max_goals"
                return [node]
            kids = self.expand(node, rng)
            if not kids:
                st.reason = "dead_end"
                return []
            rank = (lambda n: (n.h, n.f, n.id)) if cfg.beam_key == "h" else (lambda n: (n.f, n.h, n.id))
            node = min(kids, key=rank)

    def _rollouts(self, root: Node, rng: np.random.Generator) -> list[Node]:
        cfg, st = self.config, self.stats
        goals: list[Node] = []
        while st.expanded < cfg.max_expansions and len(goals) < cfg.max_goals:
            st.rollouts += 1
            node = root
            while st.expanded < cfg.max_expansions:
                st.expanded += 1
                if node.goal:
                    node.expanded = True
                    goals.append(node)
                    break
                kids = self.expand(node, rng, choose_one=True)
                if not kids:
                    break
                node = kids[0]
        st.reason = "max_goals" if len(goals) >= cfg.max_goals else "budget"
        return goals

    # --- entry point ---------------------------------------------------------------------------------
    def expand_root(self, cloud: SegmentedCloud, rng: np.random.Generator | None = None) -> list[Node]:
        """The root's children with all their cost terms (one expansion, no search, deviations scored
        eagerly): for inspection and tests."""
        rng = rng if rng is not None else np.random.default_rng(self.config.seed)
        self._setup(cloud)
        self._lazy = False
        return self.expand(self._root(), rng)

    def plan(self, cloud: SegmentedCloud, rng: np.random.Generator | None = None) -> Plan:
        """Search from ``cloud``; returns a `Plan` (``found`` False with statistics if no goal)."""
        t_start = time.perf_counter()
        rng = rng if rng is not None else np.random.default_rng(self.config.seed)
        self._setup(cloud)
        root = self._root()
        strategy = {"astar": self._astar, "beam": self._beam, "random_rollouts": self._rollouts}
        goals = strategy[self.config.strategy](root, rng)
        st = self.stats
        st.goals_found = len(goals)
        steps, predicted, cost, score = [], [], float("nan"), float("nan")
        if goals:
            best = max(goals, key=lambda n: (n.score, -n.g, -n.id))
            path = []
            n = best
            while n.parent is not None:
                path.append(n)
                n = self.nodes[n.parent]
            path.reverse()
            root.in_plan = True
            for n in path:
                n.in_plan = True
                costs = dict(n.costs, g=n.g, h=n.h)
                steps.append(PlanStep(int(n.moved), self.cloud.classes[int(n.moved)], n.T.copy(), costs))
                predicted.append(self.node_points(n))
            st.found, st.path_length = True, len(path)
            if not path:
                st.reason = "root_is_goal"
            cost, score = best.g, best.score
        st.planning_time = time.perf_counter() - t_start
        st.timing = dict(self.timing)
        st.timing["overhead"] = max(st.planning_time - sum(self.timing.values()), 0.0)
        return Plan(self.task_name, self.name, steps, st, cloud, predicted, cost, score, list(self.nodes))
