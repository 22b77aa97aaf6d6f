"""SPOT search over per-object point-cloud transformations (A*, beam width 1, random rollouts).

A state is the initial segmented cloud plus one cumulative world-frame 4x4 per visible movable object
(M x 4 x 4); a child applies one action's T to one object (new cumulative = T @ old). The search never
re-observes: every node's cloud is the initial cloud with its objects moved.

`Planner` holds a configuration, a goal and the suggesters, and nothing of any one search: each
`Planner.plan` call runs its own `Search`, so one planner may plan several clouds at once (e.g. from
several threads, as far as its suggesters allow). A `Search` keeps its problem (`SearchProblem`), its
tree and counters (`SearchState`) and its candidate generator (`candidates.CandidateGenerator`, which
builds each expansion's children and their costs); here are the strategies and the node bookkeeping.

A* variants (`PlannerConfig`): ``lazy_deviation`` (default) pushes children without the deviation term
and scores a child with the MDE only when it first reaches the front of the open list, re-queueing it if
its f grew; f = g + w c h with ``heuristic_weight`` w (> 1: weighted A*) and ``move_cost`` c, the
cost of one unit of h (None: the cheapest step cost among the root's children).

Baselines: ``beam`` keeps only the best child of each expansion (by h, or by f for ``greedy``) and
stops at the first goal or a dead end; ``random_rollouts`` picks one child uniformly among all the
candidates of a node (every object except the last-moved one, k each), rolls out to a goal or the
depth limit, and restarts from the root until the expansion budget is spent.

Duplicate detection (on by default; SPOT's original implementation has none): each object's pose is
summarised by its initial bbox centre moved by the cumulative transform (quantised to ``dup_xy``) plus
yaw and tilt (quantised to ``dup_angle``); a child whose arrangement was already reached at equal or
lower g is dropped, and a popped node superseded by a cheaper copy is skipped. Poses straddling a
quantisation boundary are not recognised as duplicates.
"""

from __future__ import annotations

import heapq
import time

import numpy as np

from spot_maniskill import se3
from spot_maniskill.cloud import SegmentedCloud
from spot_maniskill.planners.candidates import CandidateGenerator, Children, predict_deviations
from spot_maniskill.planners.collision import VoxelCollision
from spot_maniskill.planners.configs import PlannerConfig
from spot_maniskill.planners.goal import GoalSpec
from spot_maniskill.planners.interfaces import (
    DeviationEstimator,
    ObjectSuggester,
    PlacementSuggester,
    StepReachability,
)
from spot_maniskill.planners.plan import Plan, PlanStep, SearchStats
from spot_maniskill.planners.search_state import TIMERS, Node, SearchProblem, SearchState

__all__ = ["TIMERS", "Node", "Planner", "Search"]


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
        self.reachability: StepReachability | None = None
        """The robot's check of an action (set where a plan will be executed, `pipeline.with_reachability`):
        a goal is accepted only when every action on its path passes it, checked lazily at the goal."""

    def search(self, cloud: SegmentedCloud, rng: np.random.Generator | None = None) -> Search:
        """A new search from ``cloud`` (its root generated, nothing expanded); ``rng`` defaults to one
        seeded with ``config.seed``."""
        return Search(self, cloud, rng if rng is not None else np.random.default_rng(self.config.seed))

    def expand_root(self, cloud: SegmentedCloud, rng: np.random.Generator | None = None) -> list[Node]:
        """The root's children with all their cost terms (one expansion, no search, deviations scored
        eagerly): for inspection and tests. ``self.search(cloud).expand_root()`` also gives the statistics."""
        return self.search(cloud, rng).expand_root()

    def plan(self, cloud: SegmentedCloud, rng: np.random.Generator | None = None) -> Plan:
        """Search from ``cloud``; returns a `Plan` (``found`` False with statistics if no goal)."""
        return self.search(cloud, rng).run()


class Search:
    """One planning call of a `Planner` from one cloud: the tree, its statistics and the strategies."""

    def __init__(self, planner: Planner, cloud: SegmentedCloud, rng: np.random.Generator) -> None:
        self.t_start = time.perf_counter()
        cfg = self.config = planner.config
        self.planner, self.rng = planner, rng
        self.problem = SearchProblem(cloud, planner.task, planner.collision.config.accepts)
        lazy = cfg.lazy_deviation and cfg.strategy == "astar"
        self.state = SearchState(self.problem, cfg.heuristic_weight * (cfg.move_cost or 1.0), lazy)
        self.candidates = CandidateGenerator(
            cfg,
            planner.task,
            planner.placement,
            planner.object_suggester,
            planner.deviation,
            planner.collision,
            self.state,
        )
        self.root = self._make_root()

    def _exhausted(self) -> str | None:
        """Why the search must stop now ("budget": expansions, "time_budget": wall time), or None."""
        cfg = self.config
        if (
            self.stats.expanded
            >= cfg.expansion_budget(self.problem.M)
            + cfg.unreachable_goal_expansions * self.stats.unreachable_goals
        ):
            return "budget"
        if cfg.max_seconds is not None and time.perf_counter() - self.t_start > cfg.max_seconds:
            return "time_budget"
        return None

    @property
    def stats(self) -> SearchStats:
        return self.state.stats

    @property
    def nodes(self) -> list[Node]:
        return self.state.nodes

    def node_points(self, node: Node) -> np.ndarray:
        return self.state.node_points(node)

    def node_cloud(self, node: Node) -> SegmentedCloud:
        return self.state.node_cloud(node)

    # --- nodes ---------------------------------------------------------------------------------------
    def _make_root(self) -> Node:
        pb, st = self.problem, self.state
        cum = se3.identity((pb.M,))
        with st.timed("heuristic"):
            v = self.planner.task.evaluate(pb.boxes0[None], pb.context)
        key = tuple(map(tuple, pb.keys(np.arange(pb.M), cum, self.config.dup_xy, self.config.dup_angle)))
        root = Node(
            0,
            None,
            0,
            None,
            np.eye(4),
            cum,
            pb.boxes0,
            0.0,
            float(v.heuristic[0]),
            bool(v.goal[0]),
            float(v.score[0]),
            key=key,
            h_weight=st.h_weight,
        )
        st.add(root)
        st.best_g[key] = 0.0
        st.stats.generated = 1
        return root

    def _score_deviation(self, node: Node) -> None:
        """Lazy A*: add the MDE's deviation cost of the action that produced ``node`` to its g."""
        st = self.state
        parent = st.nodes[node.parent]
        action = (int(node.moved), node.T)
        dev = float(predict_deviations(self.planner.deviation, self.node_cloud(parent), [action], st)[0])
        add = self.config.w_deviation * dev
        if node.key is not None and st.best_g.get(node.key) == node.g:
            st.best_g[node.key] = node.g + add
        node.g += add
        node.pending_deviation = False
        node.costs["deviation"] = dev
        node.costs["deviation_cost"] = add
        node.costs["g_step"] += add

    def _measure_move_cost(self, node: Node, ch: Children) -> None:
        """``move_cost=None``: the cheapest root step (its deviation scored now if lazy) scales h."""
        cfg, st = self.config, self.state
        b = int(np.argmin(ch.g_step))
        if np.isnan(ch.deviation[b]):
            action = (self.problem.ids[int(ch.cols[b])], ch.T[b])
            dev = float(predict_deviations(self.planner.deviation, self.node_cloud(node), [action], st)[0])
            ch.deviation[b] = dev
            ch.g_step[b] += cfg.w_deviation * dev
        st.stats.move_cost = max(float(ch.g_step[b]), cfg.action_cost)
        st.h_weight = cfg.heuristic_weight * st.stats.move_cost

    def _child_costs(self, ch: Children, b: int) -> dict[str, float]:
        cfg = self.config
        w_c = cfg.w_collision if cfg.use_collision else 0.0
        w_d = cfg.w_deviation if cfg.use_deviation else 0.0
        return {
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

    def expand(self, node: Node, choose_one: bool = False) -> list[Node]:
        """Create (and register) the children of ``node``; duplicates are dropped when enabled."""
        cfg, st, pb = self.config, self.state, self.problem
        node.expanded = True
        ch = self.candidates.generate(node, self.rng, choose_one)
        if ch is None:
            return []
        if node.parent is None and cfg.move_cost is None and len(ch.g_step):
            self._measure_move_cost(node, ch)
        dedup = cfg.duplicate_detection and cfg.strategy != "random_rollouts"
        keys = pb.keys(ch.cols, ch.cum_moved, cfg.dup_xy, cfg.dup_angle) if dedup else None
        kids = []
        for b in range(len(ch.cols)):
            j = int(ch.cols[b])
            g = node.g + float(ch.g_step[b])
            key = None
            if dedup:
                key = list(node.key)
                key[j] = tuple(keys[b])
                key = tuple(key)
                if key in st.best_g and st.best_g[key] <= g + 1e-12:
                    st.stats.duplicates_pruned += 1
                    continue
                st.best_g[key] = g
            cum = node.cum.copy()
            cum[j] = ch.cum_moved[b]
            kid = Node(
                len(st.nodes),
                node.id,
                node.depth + 1,
                pb.ids[j],
                ch.T[b],
                cum,
                ch.boxes[b],
                g,
                float(ch.h[b]),
                bool(ch.goal[b]),
                float(ch.score[b]),
                self._child_costs(ch, b),
                key,
                pending_deviation=bool(np.isnan(ch.deviation[b])),
                h_weight=st.h_weight,
            )
            st.add(kid)
            node.children.append(kid.id)
            kids.append(kid)
        st.stats.generated += len(kids)
        return kids

    def expand_root(self) -> list[Node]:
        """The root's children with all their cost terms (one expansion, no search): deviations are scored
        eagerly from here on."""
        self.state.lazy_deviation = False
        return self.expand(self.root)

    # --- strategies ----------------------------------------------------------------------------------
    def astar(self) -> list[Node]:
        cfg, st = self.config, self.stats
        open_list = [(self.root.f, self.root.h, self.root.id)]
        goals: list[Node] = []
        while True:
            if not open_list:
                st.reason = "open_list_empty"
                break
            if (why := self._exhausted()) is not None:
                st.reason = why
                break
            _, _, nid = heapq.heappop(open_list)
            node = self.nodes[nid]
            if self._under_unreachable(node):
                continue
            best_g = self.state.best_g
            if (
                node.key is not None
                and cfg.duplicate_detection
                and node.g > best_g.get(node.key, np.inf) + 1e-12
            ):
                st.stale_skipped += 1
                continue
            if node.pending_deviation:
                self._score_deviation(node)
                if open_list and node.f > open_list[0][0] + 1e-12:
                    heapq.heappush(open_list, (node.f, node.h, node.id))
                    continue
            st.expanded += 1
            if node.goal:  # goal test at pop; a popped goal counts as an expansion, as in SPOT's original
                node.expanded = True
                if not self._path_reachable(node):
                    continue
                goals.append(node)
                if len(goals) >= cfg.max_goals:
                    st.reason = "max_goals"
                    break
                continue
            for kid in self.expand(node):
                heapq.heappush(open_list, (kid.f, kid.h, kid.id))
        return goals

    def beam(self) -> list[Node]:
        cfg, st = self.config, self.stats
        node = self.root
        while True:
            if (why := self._exhausted()) is not None:
                st.reason = why
                return []
            st.expanded += 1
            if node.goal:
                node.expanded = True
                if not self._path_reachable(node):
                    st.reason = "unreachable"
                    return []
                st.reason = "max_goals"
                return [node]
            kids = self.expand(node)
            if not kids:
                st.reason = "dead_end"
                return []
            rank = (lambda n: (n.h, n.f, n.id)) if cfg.beam_key == "h" else (lambda n: (n.f, n.h, n.id))
            node = min(kids, key=rank)

    def rollouts(self) -> list[Node]:
        cfg, st = self.config, self.stats
        goals: list[Node] = []
        while self._exhausted() is None and len(goals) < cfg.max_goals:
            st.rollouts += 1
            node = self.root
            while self._exhausted() is None:
                st.expanded += 1
                if node.goal:
                    node.expanded = True
                    if self._path_reachable(node):
                        goals.append(node)
                    break
                kids = self.expand(node, choose_one=True)
                if not kids:
                    break
                node = kids[0]
        st.reason = "max_goals" if len(goals) >= cfg.max_goals else (self._exhausted() or "budget")
        return goals

    # --- the robot's reachability ---------------------------------------------------------------------
    def _path_reachable(self, goal: Node) -> bool:
        """Check the actions on the path to ``goal`` not yet checked (`Planner.reachability`, each from its
        parent's predicted cloud), root first; False (the goal dropped) at the first the robot cannot do."""
        check = self.planner.reachability
        if check is None:
            return True
        for n in self._path(goal):
            if n.reachable is None:
                self.stats.reachability_checks += 1
                with self.state.timed("reachability"):
                    n.reachable = bool(
                        check.reachable(self.node_cloud(self.nodes[n.parent]), int(n.moved), n.T)
                    )
            if not n.reachable:
                self.stats.unreachable_goals += 1
                self._forget_subtree(n)
                return False
        return True

    def _forget_subtree(self, node: Node) -> None:
        """Release the arrangements ``node`` and its descendants hold in duplicate detection, so that a
        path the robot can do may reach them again (the goal arrangement above all)."""
        best_g, stack = self.state.best_g, [node]
        while stack:
            n = stack.pop()
            if n.key is not None and n.key in best_g and best_g[n.key] >= n.g - 1e-12:
                del best_g[n.key]
            stack.extend(self.nodes[c] for c in n.children)

    def _under_unreachable(self, node: Node) -> bool:
        """Whether an action on the path to ``node`` failed the reachability check (its subtree is dead)."""
        n = node
        while n.parent is not None:
            if n.reachable is False:
                return True
            n = self.nodes[n.parent]
        return False

    # --- result --------------------------------------------------------------------------------------
    def run(self) -> Plan:
        """Run the configured strategy from the root; returns the `Plan` of the best goal found."""
        strategy = {"astar": self.astar, "beam": self.beam, "random_rollouts": self.rollouts}
        goals = strategy[self.config.strategy]()
        return self._plan(goals)

    def _path(self, goal: Node) -> list[Node]:
        """The nodes from the root's child to ``goal``."""
        path = []
        n = goal
        while n.parent is not None:
            path.append(n)
            n = self.nodes[n.parent]
        path.reverse()
        return path

    def _plan(self, goals: list[Node]) -> Plan:
        st, pb, planner = self.stats, self.problem, self.planner
        st.goals_found = len(goals)
        steps, predicted, cost, score = [], [], float("nan"), float("nan")
        if goals:
            best = max(goals, key=lambda n: (n.score, -n.g, -n.id))
            path = self._path(best)
            self.root.in_plan = True
            for n in path:
                n.in_plan = True
                costs = dict(n.costs, g=n.g, h=n.h)
                steps.append(PlanStep(int(n.moved), pb.cloud.classes[int(n.moved)], n.T.copy(), costs))
                predicted.append(self.node_points(n))
            st.found, st.path_length = True, len(path)
            if not path:
                st.reason = "root_is_goal"
            cost, score = best.g, best.score
        timing = self.state.timing
        st.planning_time = time.perf_counter() - self.t_start
        st.timing = dict(timing)
        st.timing["overhead"] = max(st.planning_time - sum(timing.values()), 0.0)
        return Plan(
            planner.task_name, planner.name, steps, st, pb.cloud, predicted, cost, score, list(self.nodes)
        )
