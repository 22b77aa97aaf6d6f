"""The planner's point-cloud goal functions agree with the environments' simulator-side `evaluate()`."""

import numpy as np
import pytest

from spot_maniskill.envs import make_env
from spot_maniskill.observation import observe
from spot_maniskill.suites import load_suite
from spot_maniskill.surfaces import HiddenSurfaceError
from spot_maniskill.task import get_task

pytestmark = pytest.mark.sim

ORDER = ["red_block", "green_block", "blue_block"]


@pytest.fixture(scope="module")
def blocks_env():
    e = make_env("SpotBlockStacking")
    yield e
    e.close()


def _stack(dx_top=0.0, yaw_deg=(0, 20, 40), base=(0.0, 0.05)):
    objects, z = [], {"blue_block": 0.025, "green_block": 0.075, "red_block": 0.125}
    for i, cls in enumerate(ORDER):
        yaw = np.deg2rad(yaw_deg[i])
        x = base[0] + (dx_top if cls == "red_block" else 0.0)
        pose = [x, base[1], z[cls], float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]
        objects.append({"id": i, "class": cls, "size": [0.05] * 3, "pose": pose})
    return {"env_id": "SpotBlockStacking-v1", "objects": objects, "goal": {"order": ORDER}}


@pytest.mark.parametrize(
    "scene, expected",
    [
        (_stack(), True),
        (_stack(base=(-0.12, -0.1), yaw_deg=(45, 0, 10)), True),
        (_stack(dx_top=0.03), False),
        (_stack(dx_top=0.008), True),
    ],
)
def test_block_goal_matches_evaluate_on_constructed_scenes(blocks_env, scene, expected):
    obs, _ = blocks_env.reset(options={"scene": scene})
    sim = bool(blocks_env.unwrapped.evaluate()["success"][0])
    task = get_task("SpotBlockStacking-v1").make_goal(scene["goal"])
    assert sim == expected
    assert task.goal(observe(blocks_env, obs)) == sim


def test_block_goal_matches_evaluate_on_suite_scenes(blocks_env):
    task = get_task("SpotBlockStacking-v1").make_goal({"order": ORDER})
    for scene in load_suite("block_stacking/len1")[:5] + load_suite("block_stacking/len3")[:5]:
        obs, _ = blocks_env.reset(options={"scene": scene})
        cloud = observe(blocks_env, obs)
        assert not bool(blocks_env.unwrapped.evaluate()["success"][0])
        assert not task.goal(cloud)
        assert task.heuristic(cloud) >= 1


@pytest.mark.parametrize("offset, expected", [(0.0, True), (0.03, False)])
def test_two_stack_goal_of_five_blocks_matches_evaluate(blocks_env, offset, expected):
    """Five blocks, goal red/green/blue and purple/yellow (top first): the second stack's top block
    ``offset`` off in x."""
    stacks = [["red_block", "green_block", "blue_block"], ["purple_block", "yellow_block"]]
    objects = []
    for x, stack in ((-0.05, stacks[0]), (0.12, stacks[1])):
        for level, cls in enumerate(reversed(stack)):
            dx = offset if cls == "purple_block" else 0.0
            objects.append(
                {"class": cls, "size": [0.05] * 3, "pose": [x + dx, 0.0, 0.025 + 0.05 * level, 1, 0, 0, 0]}
            )
    for i, o in enumerate(objects):
        o["id"] = i
    scene = {
        "env_id": "SpotBlockStacking-v1",
        "objects": objects,
        "goal": {"type": "stack", "stacks": stacks},
    }
    obs, _ = blocks_env.reset(options={"scene": scene})
    sim = bool(blocks_env.unwrapped.evaluate()["success"][0])
    assert sim == expected
    assert get_task("SpotBlockStacking-v1").make_goal(scene["goal"]).goal(observe(blocks_env, obs)) == sim


@pytest.fixture(scope="module")
def packing_env():
    e = make_env("SpotConstrainedPacking")
    yield e
    e.close()


def test_packing_goal_matches_evaluate(packing_env):
    suite = load_suite("constrained_packing")
    goals = [s for s in suite if s.meta.get("sampler") == "goal"]
    starts = [s for s in suite if s.meta.get("sampler") != "goal"]
    assert goals and starts
    for scene in suite:
        packed = scene.meta.get("sampler") == "goal"
        task = get_task(scene.env_id).make_goal(scene.goal)
        if packed:  # the board as a planner sees it first: empty, before the blocks cover it
            obs, _ = packing_env.reset(seed=0, options={"scene": starts[0]})
            task.shelf_surface(observe(packing_env, obs))
        obs, _ = packing_env.reset(seed=0, options={"scene": scene})
        cloud = observe(packing_env, obs)
        sim = bool(packing_env.unwrapped.evaluate()["success"][0])
        assert sim == packed
        assert task.goal(cloud) == sim, scene.meta
        board = task.shelf_surface(cloud)  # height and extent from the shelf's points
        assert board.z == pytest.approx(scene.goal["shelf_height"], abs=0.002)
        assert board.xy_min[0] < -0.09 and board.xy_max[0] > 0.05 and board.xy_max[1] - board.xy_min[1] > 0.17


def test_packing_board_hidden_by_blocks_is_remembered_not_guessed(packing_env):
    """On a packed board that hides the whole board top the height is not observable: a goal that never
    saw the board says so; one that saw it keeps its estimate."""
    suite = load_suite("constrained_packing")
    hidden = []
    for scene in (s for s in suite if s.meta.get("sampler") == "goal"):
        obs, _ = packing_env.reset(seed=0, options={"scene": scene})
        cloud = observe(packing_env, obs)
        try:
            get_task(scene.env_id).make_goal(scene.goal).shelf_surface(cloud)
        except HiddenSurfaceError:
            hidden.append(cloud)
    assert hidden, "no shipped goal scene hides the whole board"
    task = get_task("SpotConstrainedPacking-v1").make_goal()
    obs, _ = packing_env.reset(seed=0, options={"scene": suite[0]})
    seen = task.shelf_surface(observe(packing_env, obs))
    assert task.shelf_surface(hidden[0]) == seen and task.goal(hidden[0])


def test_packing_goal_false_with_one_block_left_on_table(packing_env):
    scene = next(s for s in load_suite("constrained_packing") if s.meta.get("sampler") == "goal")
    task = get_task(scene.env_id).make_goal(scene.goal)
    goal = scene.to_dict()
    goal["objects"][3]["pose"][:3] = [-0.15, 0.3, goal["objects"][3]["size"][2] / 2]
    obs, _ = packing_env.reset(options={"scene": goal})
    assert not bool(packing_env.unwrapped.evaluate()["success"][0])
    assert not task.goal(observe(packing_env, obs))


@pytest.fixture(scope="module")
def bussing_env():
    e = make_env("SpotTableBussing")
    yield e
    e.close()


def _bussing_goal_scene(env, towers_index: int, seed: int):
    from spot_maniskill.scene import Scene, SceneObject
    from spot_maniskill.tasks.table_bussing import samplers as bussing_samplers
    from spot_maniskill.tasks.table_bussing.config import GOAL_TYPE, VARIANTS
    from spot_maniskill.tasks.table_bussing.tableware import TABLEWARE

    base = env.unwrapped
    classes = VARIANTS[base.variant]
    ref = classes.index("plate")
    towers = bussing_samplers.goal_states(classes, ref)[towers_index]
    poses = base.layout_towers(sorted(towers), classes, np.random.default_rng(seed))
    objects = tuple(SceneObject(i, c, TABLEWARE[c].size, poses[i]) for i, c in enumerate(classes))
    return Scene(base.spec.id, objects, {"type": GOAL_TYPE, "reference": ref}, {})


def test_bussing_goal_matches_evaluate(bussing_env):
    from spot_maniskill.tasks.table_bussing.config import VARIANTS
    from spot_maniskill.tasks.table_bussing.samplers import goal_states

    classes = VARIANTS[bussing_env.unwrapped.variant]
    n_goals = len(goal_states(classes, classes.index("plate")))
    scenes = [_bussing_goal_scene(bussing_env, i, seed=i) for i in range(n_goals)]
    scenes += (
        load_suite("table_bussing/two_plates/len2")[:3] + load_suite("table_bussing/two_plates/len4")[:2]
    )
    outcomes = []
    for scene in scenes:
        obs, _ = bussing_env.reset(options={"scene": scene})
        for _ in range(3):
            obs, *_ = bussing_env.step(None)
        sim = bool(bussing_env.unwrapped.evaluate()["success"][0])
        assert get_task(scene.env_id).make_goal(scene.goal).goal(observe(bussing_env, obs)) == sim, scene.meta
        outcomes.append(sim)
    assert outcomes[:n_goals] == [True] * n_goals and not any(outcomes[n_goals:])
