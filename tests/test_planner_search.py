"""A* and its baselines on synthetic block-stacking clouds with deterministic fixture suggesters."""

from __future__ import annotations

import math

import numpy as np
import pytest
from planner_synthetic import (
    FixedSpotsSuggester,
    HeightDeviation,
    SkewedObjectSuggester,
    block_scene,
    box_points,
    make_cloud,
    packing_scene,
    scene_of_length,
    tableware,
)

from spot_maniskill import se3
from spot_maniskill.cloud import CloudError, SegmentedCloud
from spot_maniskill.learning.checkpoints import MissingCheckpointError
from spot_maniskill.pipeline import build_planner
from spot_maniskill.planners.configs import CONFIGS
from spot_maniskill.planners.interfaces import UniformObjectSuggester, ZeroDeviation
from spot_maniskill.planners.oracles import GeometricPlacementOracle
from spot_maniskill.task import get_task

STACK = "SpotBlockStacking-v1"


def planner(name="spot", placement=None, obj=None, dev=None, task=STACK, **kw):
    return build_planner(
        task,
        planner=name,
        placement=placement or FixedSpotsSuggester(),
        object_suggester=obj or UniformObjectSuggester(),
        deviation=dev or ZeroDeviation(),
        **kw,
    )


@pytest.mark.parametrize("length", [0, 1, 2, 3, 4])
def test_astar_finds_optimal_length_plans(length):
    cloud = scene_of_length(length)
    task = get_task(STACK).make_goal()
    plan = planner().plan(cloud)
    assert plan.found and plan.stats.path_length == length == len(plan.steps)
    assert task.goal(plan.cloud_after(length))
    assert plan.stats.expanded <= 200 and plan.stats.generated > plan.stats.expanded - 1
    # cost bookkeeping: g is the sum of the step costs
    assert plan.cost == pytest.approx(sum(s.costs["g_step"] for s in plan.steps))
    if length:
        assert set(plan.stats.timing) == {
            "suggester",
            "object_suggester",
            "deviation",
            "collision",
            "heuristic",
            "reachability",
            "overhead",
        }


def test_astar_with_geometric_oracle_random_scenes():
    for seed in range(2):
        cloud = scene_of_length(3, np.random.default_rng(seed))
        plan = planner(placement=GeometricPlacementOracle()).plan(cloud)
        assert plan.found and plan.stats.path_length == 3
        assert get_task(STACK).make_goal().goal(plan.cloud_after(3))


def test_no_plan_is_a_normal_result_with_statistics():
    cloud = scene_of_length(2)
    plan = planner(placement=FixedSpotsSuggester(stack=False), max_expansions=25).plan(cloud)
    assert not plan.found and plan.steps == [] and plan.stats.path_length == -1
    assert plan.stats.reason == "budget" and plan.stats.expanded == 25 and plan.stats.generated > 25
    assert "no plan" in plan.describe()
    shallow = planner(placement=FixedSpotsSuggester(stack=False), max_depth=1).plan(cloud)
    assert not shallow.found and shallow.stats.reason == "open_list_empty"


def test_the_node_budget_grows_with_the_object_count_beyond_the_one_it_is_sized_for():
    cloud = scene_of_length(2)
    n = len(cloud.movable_ids)
    grown = planner(placement=FixedSpotsSuggester(stack=False), max_expansions=25, budget_objects=n - 1).plan(
        cloud
    )
    assert grown.stats.reason == "budget" and grown.stats.expanded == math.ceil(25 * n / (n - 1)) > 25
    fixed = planner(placement=FixedSpotsSuggester(stack=False), max_expansions=25, budget_objects=n).plan(
        cloud
    )
    assert fixed.stats.expanded == 25


def test_last_moved_object_is_not_moved_again_and_depth_limit():
    plan = planner(max_depth=2, max_expansions=60).plan(scene_of_length(4))
    nodes = {n.id: n for n in plan.search_graph}
    for n in plan.search_graph:
        assert n.depth <= 2
        if n.parent is not None and nodes[n.parent].moved is not None:
            assert n.moved != nodes[n.parent].moved


def test_the_default_depth_limit_grows_with_the_objects_past_four():
    from spot_maniskill.planners.configs import SPOT

    assert [SPOT.depth_limit(m) for m in (3, 4, 5, 6)] == [6, 6, 10, 12]  # the paper's 6, then 2 M
    assert SPOT.with_(max_depth=6).depth_limit(6) == 6


def test_multi_goal_picks_best_score():
    # two goal spots for the last move: on green exactly, or 1 cm off (still a goal, worse alignment)
    class TwoWays(FixedSpotsSuggester):
        def suggest(self, cloud, object_ids, k, rng):
            out = super().suggest(cloud, object_ids, k, rng)
            res = []
            for Ts, _ in out:
                off = Ts.copy()
                off[:, 0, 3] += 0.01
                res.append((np.concatenate([off, Ts]), np.full(2 * len(Ts), 1 / (2 * len(Ts)))))
            return res

    cloud = scene_of_length(1)
    first = planner(placement=TwoWays(), max_goals=1).plan(cloud)
    best = planner(placement=TwoWays(), max_goals=4).plan(cloud)
    assert first.found and best.found and best.stats.goals_found > 1
    assert best.score > first.score - 1e-12
    assert best.score == pytest.approx(0.0, abs=1e-6)  # the exactly aligned stack wins


def _by_action(nodes):
    return {(n.moved, np.round(n.T, 6).tobytes()): n.costs for n in nodes}


TERMS = {
    "no_collision": "collision_cost",
    "no_deviation": "deviation_cost",
    "no_probability": "probability_cost",
    "no_object_suggester": "probability_cost",
}


@pytest.mark.parametrize("name", sorted(TERMS))
def test_each_ablation_changes_exactly_its_term(name):
    cloud = scene_of_length(4)
    kw = dict(obj=SkewedObjectSuggester(), dev=HeightDeviation())
    base = _by_action(planner("spot", **kw).expand_root(cloud))
    abl = _by_action(planner(name, **kw).expand_root(cloud))
    assert base.keys() == abl.keys() and len(base) >= 12
    weighted = {"collision_cost", "deviation_cost", "probability_cost"}
    changed = set()
    for key in base:
        for term in weighted:
            if base[key][term] != pytest.approx(abl[key][term]):
                changed.add(term)
        if name != "no_object_suggester":
            assert base[key]["p_object"] == pytest.approx(abl[key]["p_object"])
        sum_terms = sum(abl[key][t] for t in weighted) + abl[key]["action"]
        assert abl[key]["g_step"] == pytest.approx(sum_terms)
    assert changed == {TERMS[name]}
    if name == "no_object_suggester":
        assert all(c["p_object"] == pytest.approx(1 / 3) for c in abl.values())
    elif name != "no_probability":
        assert all(c[TERMS[name]] == 0.0 for c in abl.values())
    else:
        assert all(c["probability_cost"] == 0.0 for c in abl.values())


def test_duplicate_detection_prunes_revisited_arrangement():
    class WithIdentity(FixedSpotsSuggester):  # also proposes "put it back where it is"
        def suggest(self, cloud, object_ids, k, rng):
            return [
                (np.concatenate([np.eye(4)[None], T]), np.r_[0.5, p / 2])
                for T, p in super().suggest(cloud, object_ids, k, rng)
            ]

    cloud = scene_of_length(2)
    kids = planner(placement=WithIdentity()).expand_root(cloud)
    assert all(not np.allclose(k.T, np.eye(4)) for k in kids)  # the root arrangement itself is pruned
    on = planner(placement=WithIdentity(), max_expansions=40, max_goals=50).plan(scene_of_length(4))
    off = planner("no_duplicate_detection", placement=WithIdentity(), max_expansions=40, max_goals=50).plan(
        scene_of_length(4)
    )
    assert on.stats.duplicates_pruned > 0 and off.stats.duplicates_pruned == 0
    seen: dict[tuple, list[float]] = {}
    for n in on.search_graph:  # an arrangement re-enters the tree only if reached more cheaply
        seen.setdefault(n.key, []).append(n.g)
    assert all(all(b < a for a, b in zip(gs, gs[1:], strict=False)) for gs in seen.values())
    assert len({n.key for n in off.search_graph}) < len(off.search_graph)


def test_beam_greedy_and_random_rollouts():
    cloud = scene_of_length(2)
    beam = planner("beam").plan(cloud)
    assert beam.found and beam.stats.path_length == 2 and beam.stats.expanded == 3
    greedy = planner("greedy").plan(cloud)
    assert greedy.found and greedy.stats.path_length == 2
    hard = planner("beam").plan(scene_of_length(4))  # greedy on h cannot unstack: dead end or budget
    assert hard.stats.expanded <= 200
    rr = planner("random_rollouts").plan(cloud)
    assert rr.stats.expanded <= 200 and rr.stats.rollouts >= 1
    assert rr.stats.generated - 1 <= rr.stats.expanded  # one child per expansion
    if rr.found:
        assert get_task(STACK).make_goal().goal(rr.cloud_after(len(rr.steps)))
    rr2 = planner("random_rollouts").plan(cloud)
    assert rr2.stats.expanded == rr.stats.expanded and rr2.found == rr.found  # seeded: deterministic


def test_cloud_errors_and_occluded_objects():
    with pytest.raises(CloudError, match="empty"):
        planner().plan(SegmentedCloud(np.zeros((0, 3)), np.zeros(0, int), {}))
    pts = box_points((0, 0, 0.025))
    pts[3, 1] = np.nan
    with pytest.raises(CloudError, match="NaN"):
        SegmentedCloud(pts, np.zeros(len(pts), int), {0: "red_block"})
    cloud = scene_of_length(1)
    # a fully occluded distractor the goal does not need: plannable
    with_ghost = SegmentedCloud(cloud.points, cloud.object_ids, {**cloud.classes, 7: "yellow_block"})
    assert with_ghost.missing_objects() == {7: "yellow_block"}
    plan = planner().plan(with_ghost)
    assert plan.found and plan.stats.path_length == 1
    # a fully occluded block the goal needs: a message naming it
    no_red = cloud.select(cloud.object_ids != 0)
    with pytest.raises(CloudError, match="red_block#0"):
        planner().plan(no_red)


def test_each_model_set_loads_from_its_own_folder(tmp_path, monkeypatch):
    from spot_maniskill.learning.loading import UnknownModelSetError, model_set_dir

    monkeypatch.setenv("SPOT_CHECKPOINT_DIR", str(tmp_path))
    assert model_set_dir("sim") == tmp_path and model_set_dir("video") == tmp_path / "video"
    mine = tmp_path / "mine"
    mine.mkdir()
    assert model_set_dir(str(mine)) == mine  # a folder of checkpoints you trained
    with pytest.raises(
        UnknownModelSetError, match="unknown model set 'phone'; choose from sim, video or a folder"
    ):
        build_planner(STACK, planner="spot", models="phone")
    with pytest.raises(MissingCheckpointError, match=r"mine/SpotBlockStacking-v1/dense_head\.pt"):
        build_planner(STACK, planner="spot", models=str(mine))
    with pytest.raises(
        MissingCheckpointError,
        match=r"video/SpotBlockStacking-v1/dense_head\.pt: record and extract video with `python -m "
        r"spot_maniskill\.learning\.video_demos record",
    ):
        build_planner(STACK, planner="spot", models="video")


def test_learned_defaults_raise_with_training_command(tmp_path):
    with pytest.raises(
        MissingCheckpointError, match=r"python -m spot_maniskill\.train placement --env SpotBlockStacking-v1"
    ):
        build_planner(STACK, planner="spot", checkpoint_dir=tmp_path)
    assert set(CONFIGS) >= {"spot", "beam", "random_rollouts", "greedy", "no_object_suggester", "no_collision",
                            "no_deviation", "no_probability", "no_duplicate_detection"}  # fmt: skip


def test_packing_and_bussing_plans_with_oracle():
    cloud = packing_scene({0: (0.1, -0.1)}, {1: (-0.15, 0.1), 2: (-0.15, -0.1)})
    plan = planner(placement=GeometricPlacementOracle(), task="SpotConstrainedPacking-v1").plan(cloud)
    assert plan.found and plan.stats.path_length == 2
    assert get_task("SpotConstrainedPacking-v1").make_goal().goal(plan.cloud_after(2))
    assert "shelf" in plan.describe()
    bus = make_cloud(
        [
            ("plate", tableware("plate", 0.0, 0.0)),
            ("cup", tableware("cup", 0.15, 0.15)),
            ("bowl", tableware("bowl", -0.15, 0.1)),
        ]
    )
    plan = planner(placement=GeometricPlacementOracle(), task="SpotTableBussing-v1").plan(bus)
    assert plan.found and get_task("SpotTableBussing-v1").make_goal().goal(plan.cloud_after(len(plan.steps)))
    assert plan.stats.path_length == 2


def test_yawed_block_moves_keep_rigidity():
    cloud = block_scene(
        {"blue_block": (0.0, 0.0, 0), "green_block": (0.1, 0.0, 0), "red_block": (-0.1, 0.1, 0)},
        yaw={"green_block": 0.3},
    )
    plan = planner(placement=GeometricPlacementOracle()).plan(cloud)
    assert plan.found
    for i, step in enumerate(plan.steps):
        before = plan.cloud_after(i).object_points(step.object_id)
        after = plan.cloud_after(i + 1).object_points(step.object_id)
        np.testing.assert_allclose(se3.apply(step.transform, before), after, atol=1e-5)


def test_batched_child_heuristics_match_per_cloud_evaluation():
    p = planner(placement=GeometricPlacementOracle())
    cloud = scene_of_length(3, np.random.default_rng(3))
    search = p.search(cloud)
    kids = search.expand_root()
    task = get_task(STACK).make_goal()
    assert len(kids) > 10
    for kid in kids:
        h, goal, score = task.evaluate_cloud(search.node_cloud(kid))
        assert kid.h == pytest.approx(h) and kid.goal == goal and kid.score == pytest.approx(score, abs=1e-6)


def test_object_suggester_may_return_an_array():
    class ArraySuggester:
        def object_probabilities(self, cloud):
            return np.array([0.5, 0.3, 0.2])

    kids = planner(obj=ArraySuggester()).expand_root(scene_of_length(2))
    assert {k.moved: k.costs["p_object"] for k in kids} == {0: 0.5, 1: 0.3, 2: 0.2}


def test_geometric_oracle_proposals_from_points_only():
    cloud = scene_of_length(2)  # three blocks on the table
    (T, p), (T2, _) = GeometricPlacementOracle().suggest(cloud, [0, 1], 10, np.random.default_rng(0))
    assert T.shape == (10, 4, 4) and p.shape == (10,) and p.sum() == pytest.approx(1.0)
    red = cloud.object_points(0)
    boxes = cloud.object_bounds()
    moved = [se3.apply(t, red) for t in T]
    # the first two proposals put red's bbox bottom on green's / blue's bbox top, centred
    for m, q in zip(moved[:2], (1, 2), strict=True):
        assert m[:, 2].min() == pytest.approx(boxes[q, 1, 2], abs=1e-5)
        np.testing.assert_allclose((m.min(0) + m.max(0))[:2] / 2, boxes[q].mean(0)[:2], atol=1e-5)
    # the rest are table spots clear of the other blocks
    for m in moved[2:]:
        assert m[:, 2].min() == pytest.approx(0.0, abs=1e-5)  # bbox bottom onto the table top (z = 0)
        for q in (1, 2):
            assert np.abs((m.min(0) + m.max(0))[:2] / 2 - boxes[q].mean(0)[:2]).max() > 0.05
    assert p[0] > p[-1]  # stacking proposals are weighted higher


def test_geometric_oracle_skips_no_op_stacking():
    cloud = scene_of_length(1)  # green already rests on blue, red on the table elsewhere
    ((T, _),) = GeometricPlacementOracle().suggest(cloud, [1], 10, np.random.default_rng(0))
    green = cloud.object_points(1)
    boxes = cloud.object_bounds()
    centres = [(lambda m: (m.min(0) + m.max(0)) / 2)(se3.apply(t, green)) for t in T]
    assert not any(np.linalg.norm(c[:2] - boxes[2].mean(0)[:2]) < 0.03 for c in centres)  # no "onto blue"
    assert any(np.linalg.norm(c[:2] - boxes[0].mean(0)[:2]) < 1e-5 for c in centres)  # "onto red" is offered


def test_corrupt_checkpoint_names_its_training_command(tmp_path):
    from spot_maniskill.learning.checkpoints import CheckpointError

    (tmp_path / STACK).mkdir()
    (tmp_path / STACK / "taxposed.pt").write_bytes(b"")
    with pytest.raises(
        CheckpointError, match="corrupt or unreadable.*python -m spot_maniskill.train placement"
    ):
        build_planner(STACK, planner="spot", placement="taxposed", checkpoint_dir=tmp_path)


def test_planners_do_not_import_the_learning_code_or_the_tasks():
    import ast
    from pathlib import Path

    import spot_maniskill.planners

    for path in Path(spot_maniskill.planners.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom | ast.Import):
                names = (
                    [node.module or ""] if isinstance(node, ast.ImportFrom) else [a.name for a in node.names]
                )
                for name in names:
                    assert not name.startswith(("spot_maniskill.learning", "spot_maniskill.tasks")), (
                        path,
                        name,
                    )


@pytest.mark.parametrize("length", [2, 4])
def test_lazy_deviation_scoring_matches_eager_and_scores_fewer_children(length):
    cloud = scene_of_length(length)
    kw = dict(obj=SkewedObjectSuggester(), dev=HeightDeviation())
    eager = planner(lazy_deviation=False, **kw).plan(cloud)
    lazy = planner(lazy_deviation=True, **kw).plan(cloud)
    assert eager.found and lazy.found
    assert lazy.cost == pytest.approx(eager.cost) and lazy.stats.path_length == eager.stats.path_length
    # every plan step carries its scored deviation, and g is the sum of the full step costs
    assert all(np.isfinite(s.costs["deviation"]) for s in lazy.steps)
    assert lazy.cost == pytest.approx(sum(s.costs["g_step"] for s in lazy.steps))
    st = eager.stats  # eager scoring runs before duplicates are dropped
    assert st.deviations_scored == st.generated - 1 + st.duplicates_pruned
    assert lazy.stats.deviations_scored < eager.stats.deviations_scored
    unscored = [n for n in lazy.search_graph if n.pending_deviation]
    assert unscored and all(not n.expanded for n in unscored)


def test_heuristic_weight_is_weighted_astar():
    cloud = scene_of_length(4)
    kw = dict(obj=SkewedObjectSuggester(), dev=HeightDeviation())
    plain = planner(heuristic_weight=1.0, move_cost=1.0, **kw).plan(cloud)
    weighted = planner(heuristic_weight=3.0, move_cost=1.0, **kw).plan(cloud)
    assert plain.found and weighted.found
    assert weighted.stats.expanded < plain.stats.expanded
    assert weighted.cost >= plain.cost - 1e-9  # plain A* is optimal for this fixture
    assert all(n.f == pytest.approx(n.g + 3.0 * n.h) for n in weighted.search_graph)
    # measured move cost: the cheapest step among the root's children scales h
    auto = planner(heuristic_weight=1.5, move_cost=None, **kw).plan(cloud)
    root_kids = [n for n in auto.search_graph if n.parent == 0]
    c = auto.stats.move_cost
    assert auto.found and any(
        n.costs["g_step"] == pytest.approx(c) for n in root_kids if not n.pending_deviation
    )
    assert all(n.f == pytest.approx(n.g + 1.5 * c * n.h) for n in auto.search_graph if n.parent is not None)


def test_objects_the_suggester_rules_out_are_not_expanded():
    class RulesOutRed:  # p(red) ~ 0: red is never proposed while any other object may move
        def object_probabilities(self, cloud):
            ids = cloud.movable_ids
            w = np.array([1e-4 if cloud.classes[i] == "red_block" else 1.0 for i in ids])
            return dict(zip(ids, w / w.sum(), strict=True))

    cloud = scene_of_length(2)
    red = next(i for i, c in cloud.classes.items() if c == "red_block")
    pruned = planner(obj=RulesOutRed(), object_prune_ratio=0.2, max_expansions=30).plan(cloud)
    assert pruned.stats.objects_pruned > 0
    assert all(n.moved != red for n in pruned.search_graph)
    full = planner(obj=RulesOutRed(), object_prune_ratio=0.0, max_expansions=30).plan(cloud)
    assert full.stats.objects_pruned == 0 and any(n.moved == red for n in full.search_graph)


def _summary(plan):
    steps = [(s.object_id, s.transform.tobytes(), tuple(sorted(s.costs.items()))) for s in plan.steps]
    st = plan.stats
    counts = (st.found, st.reason, st.expanded, st.generated, st.duplicates_pruned, st.deviations_scored)
    nodes = [(n.id, n.parent, n.moved, n.g, n.h, n.key) for n in plan.search_graph]
    return steps, counts, plan.cost, plan.score, nodes


@pytest.mark.parametrize("name", ["spot", "random_rollouts"])
def test_one_planner_plans_two_clouds_at_once_as_one_after_the_other(name):
    import threading
    import time

    class Yielding(FixedSpotsSuggester):  # sleeps in every call so that the two searches interleave
        def __init__(self):
            super().__init__()
            self.calls = []

        def suggest(self, cloud, object_ids, k, rng):
            self.calls.append(threading.get_ident())
            time.sleep(0.002)
            return super().suggest(cloud, object_ids, k, rng)

    placement = Yielding()
    p = planner(name, placement=placement, obj=SkewedObjectSuggester(), dev=HeightDeviation())
    clouds = [scene_of_length(3), scene_of_length(4, np.random.default_rng(1))]
    alone = [_summary(p.plan(c, np.random.default_rng(i))) for i, c in enumerate(clouds)]
    placement.calls.clear()
    together: list = [None, None]
    start = threading.Barrier(2)

    def work(i):
        start.wait()
        together[i] = _summary(p.plan(clouds[i], np.random.default_rng(i)))

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    switches = sum(a != b for a, b in zip(placement.calls, placement.calls[1:]))
    assert switches > 1  # the calls of the two searches alternated
    assert alone[0] != alone[1] and together == alone


class RefusesFromSpot:
    """Reachability fixture: the robot cannot pick ``cls`` where it stands at ``xy`` and put it on a block
    (it can move it to the table from there, and stack it from anywhere else)."""

    def __init__(self, cls: str, xy) -> None:
        self.cls, self.xy, self.calls = cls, np.asarray(xy, dtype=float), 0

    def reachable(self, cloud, object_id, T):
        self.calls += 1
        if cloud.classes[object_id] != self.cls:
            return True
        pts = cloud.object_points(object_id)
        at_spot = np.linalg.norm(pts[:, :2].mean(0) - self.xy) < 0.01
        onto_block = se3.apply(T, pts)[:, 2].min() > 0.02
        return not (at_spot and onto_block)


def test_goals_whose_path_the_robot_cannot_do_are_dropped_and_the_search_goes_around():
    cloud = scene_of_length(2)  # blue, green and red on the table: green onto blue, red onto green
    p = planner()
    plain = p.plan(cloud)
    assert plain.found and [s.object_class for s in plain.steps] == ["green_block", "red_block"]
    check = RefusesFromSpot("green_block", (0.1, 0.0))
    p.reachability = check
    plan = p.plan(cloud)
    assert plan.found and plan.stats.unreachable_goals >= 1 and plan.stats.reachability_checks == check.calls
    assert plan.stats.path_length >= 3 and plan.steps[-1].object_class == "red_block"
    clouds = [cloud, *(SegmentedCloud(pts, cloud.object_ids, cloud.classes) for pts in plan.predicted)]
    assert all(
        check.reachable(c, s.object_id, s.transform) for c, s in zip(clouds[:-1], plan.steps, strict=True)
    )


def test_a_robot_that_can_do_nothing_gets_no_plan_and_a_longer_budget():
    class Nothing:
        def reachable(self, cloud, object_id, T):
            return False

    p = planner(max_expansions=30)
    p.reachability = Nothing()
    plan = p.plan(scene_of_length(2))
    st = plan.stats
    assert not plan.found and st.unreachable_goals >= 1
    assert st.reason == "budget" or st.reason == "open_list_empty"
    assert st.expanded <= 30 + p.config.unreachable_goal_expansions * st.unreachable_goals
    beam = planner("beam")
    beam.reachability = Nothing()
    assert beam.plan(scene_of_length(2)).stats.reason == "unreachable"
