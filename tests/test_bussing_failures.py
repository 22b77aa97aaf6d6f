"""The table-bussing failure classifier (`benchmarks/bussing_failures.py`) on synthetic clouds: towers are
read from boxes, and a search whose placement model never proposes the needed move is classified so."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from planner_synthetic import FixedSpotsSuggester, make_cloud, tableware

from spot_maniskill.pipeline import build_planner
from spot_maniskill.planners.interfaces import UniformObjectSuggester, ZeroDeviation
from spot_maniskill.tasks.table_bussing.samplers import plan_lengths

BUSSING = "SpotTableBussing-v1"
_path = Path(__file__).resolve().parents[1] / "benchmarks" / "bussing_failures.py"
_spec = importlib.util.spec_from_file_location("bussing_failures", _path)
failures = importlib.util.module_from_spec(_spec)
sys.modules["bussing_failures"] = failures
_spec.loader.exec_module(failures)


def _scene():
    """Plate 0 (the reference) with cup 1 on it; plate 2 and bowl 3 on the table: the cup must come off
    before plate 2 can go on plate 0, then the bowl, then the cup (4 moves)."""
    cloud = make_cloud(
        [
            ("plate", tableware("plate", 0.0, 0.0)),
            ("cup", tableware("cup", 0.0, 0.0, z0=0.02)),
            ("plate", tableware("plate", 0.25, 0.2)),
            ("bowl", tableware("bowl", -0.2, 0.2)),
        ]
    )
    return cloud, frozenset({(0, 1), (2,), (3,)})


def _planner(placement, **kw):
    return build_planner(
        BUSSING,
        {"reference": 0},
        "spot",
        placement,
        UniformObjectSuggester(),
        ZeroDeviation(),
        disabled_priors=("centred_support", "class_rules", "top_down", "support_snap"),
        **kw,
    )


def test_towers_are_read_from_the_boxes_and_moves_recovered():
    cloud, towers = _scene()
    search = _planner(FixedSpotsSuggester()).search(cloud)
    pb = search.problem
    assert failures.symbolic_state(search.root.boxes, pb.radius0, pb.ids) == towers
    after = frozenset({(0,), (1,), (2,), (3,)})
    assert failures.move_between(towers, after) == (1, None)  # the cup onto the table
    assert failures.move_between(after, frozenset({(0, 2), (1,), (3,)})) == (2, 0)


def test_a_move_the_placement_model_never_proposes_is_classified_never_proposed():
    cloud, towers = _scene()
    classes = ("plate", "cup", "plate", "bowl")
    dist = plan_lengths(classes, 0)
    assert dist[towers] == 4
    # only free table spots: the plates never go onto each other
    spots = ((0.3, -0.3), (-0.3, -0.3), (0.0, 0.45))
    search = _planner(FixedSpotsSuggester(spots, stack=False), max_expansions=30).search(cloud)
    search.state.trace = []
    plan = search.run()
    assert not plan.found and search.state.trace
    out = failures.classify(
        search, SimpleNamespace(meta={"towers": [list(t) for t in towers]}), dist, classes
    )
    assert out["class"] == "never_proposed", out
    assert out["remaining"] <= 3 and all(host is not None for _, host in out["needed"])
    record = search.state.trace[0]
    assert {"node", "object", "host", "passes", "p"} <= set(record) and np.all(record["host"] == -1)


def test_a_dish_snapped_onto_a_tower_rests_in_its_top_dish_even_where_its_points_are_hidden():
    """The first failing kind (`wrong_height`): a cup proposed over a plate-bowl-bowl tower whose bowls
    were seen with their middles hidden. Dropped onto the visible points alone it falls through to the
    plate; the support snap rests it in the top bowl."""
    from spot_maniskill import se3
    from spot_maniskill.cloud import SegmentedCloud
    from spot_maniskill.learning.refinement import snap_to_support
    from spot_maniskill.shapes import object_corners

    full = make_cloud(
        [
            ("plate", tableware("plate", 0.0, 0.0)),
            ("bowl", tableware("bowl", 0.0, 0.0, z0=0.02)),
            ("bowl", tableware("bowl", 0.005, 0.0, z0=0.08)),
            ("cup", tableware("cup", 0.3, 0.0)),
        ]
    )
    hidden = np.isin(full.object_ids, [1, 2]) & (np.linalg.norm(full.points[:, :2], axis=1) < 0.065)
    cloud = SegmentedCloud(full.points[~hidden], full.object_ids[~hidden], full.classes)
    ids = cloud.known_movable_ids
    corners = dict(zip(ids, object_corners(cloud, ids)))
    T = snap_to_support(se3.make_transform(translation=[-0.29, 0.01, 0.3]), cloud, 3, corners, order=0)
    cup = se3.apply(T, cloud.object_points(3).astype(np.float64))
    top_bowl_bottom = cloud.object_points(2)[:, 2].min()
    assert cup[:, 2].min() == pytest.approx(top_bowl_bottom, abs=0.003)
    assert np.linalg.norm(cup[:, :2].mean(axis=0) - [0.005, 0.0]) < 0.005  # on the top bowl's axis


@pytest.mark.sim
@pytest.mark.parametrize(
    "scene",
    [
        "table_bussing/diagnose/two_bowls/len4/004.json",  # was wrong_height: a cup onto plate-bowl-bowl
        "table_bussing/diagnose/two_plates/len4/022.json",  # was wrong_height: a cup onto plate-bowl-plate
        "table_bussing/diagnose/two_plates/len4/002.json",  # was pruned:centred: a plate onto the reference
        # was never_proposed: bowl, plate, reference, cup; h now counts the cup's two moves
        "table_bussing/diagnose/two_plates/len5/002.json",
        # with 3 placements per object: never_proposed, a bowl into the bowl on the reference; and
        # pruned:centred, the plate and the bowl proposed onto the reference only half on it
        "table_bussing/holdout/two_bowls/len5/009.json",
        "table_bussing/holdout/two_plates/len5/005.json",
        # with a 5 % mode floor: never_proposed, the cup into the bowl topping reference-plate-bowl, and a
        # bowl into the bowl on the reference; pruned:centred, plate 1 onto the bowl on the reference
        "table_bussing/report/two_plates/len5/007.json",
        "table_bussing/two_bowls/len5/004.json",
        "table_bussing/report/two_plates/len5/011.json",
    ],
)
def test_start_states_of_the_failing_kinds_plan_within_the_budget(scene, bussing_env):
    from spot_maniskill.observation import observe
    from spot_maniskill.scene import Scene
    from spot_maniskill.suites import SCENES_DIR

    s = Scene.load(SCENES_DIR / scene)
    obs, _ = bussing_env.reset(seed=0, options={"scene": s})
    plan = build_planner(BUSSING, s.goal).plan(observe(bussing_env, obs), np.random.default_rng(0))
    assert plan.found and len(plan.steps) <= s.meta["plan_length"] + 1


@pytest.fixture(scope="module")
def bussing_env():
    from spot_maniskill.envs import make_env

    env = make_env(BUSSING)
    yield env
    env.close()


@pytest.mark.sim
def test_a_bowl_seen_under_a_lid_is_not_lowered_around_the_cup(bussing_env):
    """A bowl under a plate lying on it like a lid shows only its outside, so a plan could put the cup on
    the plate first and then lower the bowl around it without any point colliding (the bowl then sat on
    the cup and the episode failed). The top-down prior's `lowered_over` drops such placements: no step
    of the plan comes down over an object standing on its host."""
    from spot_maniskill.observation import observe
    from spot_maniskill.planners.collision import disc_host, lowered_over
    from spot_maniskill.scene import Scene
    from spot_maniskill.shapes import object_boxes
    from spot_maniskill.suites import SCENES_DIR

    s = Scene.load(SCENES_DIR / "table_bussing/holdout/two_plates/len3/001.json")
    assert s.meta["towers"] == [[3], [2, 1], [0]]  # cup; bowl under plate 1; the reference
    obs, _ = bussing_env.reset(seed=0, options={"scene": s})
    plan = build_planner(BUSSING, s.goal).plan(observe(bussing_env, obs), np.random.default_rng(0))
    assert plan.found
    ids = plan.initial.known_movable_ids
    first = object_boxes(plan.initial, ids)
    radius = 0.25 * (first[:, 1, :2] - first[:, 0, :2]).sum(-1)  # as the search reads footprints
    for i, step in enumerate(plan.steps, 1):
        boxes = object_boxes(plan.cloud_after(i), ids)[None]
        j = ids.index(step.object_id)
        assert not lowered_over(boxes, j, 0.01, disc_host(boxes, radius, j))[0], plan.describe()


@pytest.mark.sim
def test_a_bowl_pinched_beside_a_cup_leaves_the_cup_standing():
    """The cup stands 1.8 cm from the bowl's lip, on the far side from the robot, where the first rim pinch
    goes: its outer finger came down inside the cup and dragged it along (then the cup lay on its side,
    out of every pinch's reach). With the executor's finger clearance the bowl is pinched elsewhere."""
    from spot_maniskill import se3
    from spot_maniskill.envs import make_env
    from spot_maniskill.execution import execute_step
    from spot_maniskill.observation import observe
    from spot_maniskill.scene import Scene
    from spot_maniskill.suites import SCENES_DIR

    s = Scene.load(SCENES_DIR / "table_bussing/report/two_plates/len2/009.json")
    env = make_env(BUSSING, control_mode="pd_joint_pos")
    try:
        obs, _ = env.reset(seed=0, options={"scene": s})
        cloud = observe(env, obs)
        plan = build_planner(BUSSING, s.goal).plan(cloud, np.random.default_rng(0))
        step = plan.steps[0]
        assert plan.found and cloud.classes[step.object_id] == "bowl"
        cup = next(i for i, c in cloud.classes.items() if c == "cup")
        before = se3.pose_to_matrix(env.unwrapped.object_poses()[0, cup].numpy())
        result = execute_step(env, cloud, step.object_id, step.transform)
        after = se3.pose_to_matrix(env.unwrapped.object_poses()[0, cup].numpy())
    finally:
        env.close()
    assert result.ok, result.to_dict()
    assert np.linalg.norm(after[:3, 3] - before[:3, 3]) < 0.005  # the cup stayed where it stood
    assert after[2, 2] > np.cos(np.deg2rad(5.0))  # upright


@pytest.mark.sim
def test_seven_dishes_plan_with_the_stacking_rule_in_the_heuristic(bussing_env):
    """Seven dishes at six optimal moves, where the cup in a bowl and a cup put on the tower too early are
    dead ends a count of dishes still to move does not see: with the rule's moves in the heuristic the
    four-dish models plan it in a few expansions, ending with one cup in the other."""
    from spot_maniskill.observation import observe
    from spot_maniskill.scene import Scene
    from spot_maniskill.suites import SCENES_DIR

    s = Scene.load(SCENES_DIR / "table_bussing/seven_dishes/len6/002.json")
    assert s.meta["towers"] == [
        [4, 6],
        [1],
        [0, 3, 2, 5],
    ]  # a cup in bowl 4, the other on the reference's tower
    obs, _ = bussing_env.reset(seed=0, options={"scene": s})
    plan = build_planner(BUSSING, s.goal).plan(observe(bussing_env, obs), np.random.default_rng(0))
    assert plan.found and len(plan.steps) <= 7 and plan.stats.expanded < 50, plan.describe()
    last = [step.object_id for step in plan.steps[-2:]]
    assert sorted(last) == [5, 6]  # the cups come last, one onto the other
