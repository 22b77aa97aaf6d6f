"""SpotBlockStacking-v1: creation, seeding, segmented clouds, scene files, success, samplers."""

import json

import numpy as np
import pytest

from spot_maniskill.envs import make_env
from spot_maniskill.observation import observe
from spot_maniskill.scene import Scene, SceneError
from spot_maniskill.tasks.block_stacking import samplers as block_samplers
from spot_maniskill.tasks.block_stacking.config import block_classes

ORDER = ("red_block", "green_block", "blue_block")


@pytest.fixture(scope="module")
def env():
    e = make_env("SpotBlockStacking")
    yield e
    e.close()


def _positions(env):
    return env.unwrapped.object_poses()[0, :, :3].numpy()


@pytest.mark.sim
def test_reset_is_deterministic_by_seed(env):
    env.reset(seed=11)
    a = env.unwrapped.episode_scene()
    pa = _positions(env)
    env.reset(seed=11)
    assert env.unwrapped.episode_scene() == a
    np.testing.assert_allclose(_positions(env), pa, atol=1e-6)
    env.reset(seed=12)
    assert env.unwrapped.episode_scene() != a


@pytest.mark.sim
def test_every_block_has_points_and_segmentation_is_right(env):
    for seed in range(4):
        obs, _ = env.reset(seed=seed)
        cloud = observe(env, obs)
        assert cloud.missing_objects() == {}
        assert cloud.classes[0] == "red_block" and cloud.classes[2] == "blue_block"
        assert np.sum(cloud.object_ids == -1) > 100  # cropped, subsampled table
        pos = _positions(env)
        for oid in cloud.movable_ids:
            pts = cloud.object_points(oid)
            assert len(pts) > 50
            centre = (pts.min(0) + pts.max(0)) / 2
            assert np.linalg.norm(centre[:2] - pos[oid, :2]) < 0.03, (seed, oid)
            assert np.all(np.abs(pts[:, 2] - pos[oid, 2]) < 0.04)
        assert not np.any(cloud.points[:, 2] < -0.03)  # no ground points


@pytest.mark.sim
def test_scene_file_round_trip_through_reset(env, tmp_path):
    env.reset(seed=5)
    path = env.unwrapped.current_scene().save(tmp_path / "scene.json")
    before = _positions(env)
    env.reset(seed=99)
    env.reset(options={"scene": str(path)})
    np.testing.assert_allclose(_positions(env), before, atol=1e-5)
    assert Scene.load(path) == env.unwrapped.current_scene().__class__.load(path)


def _stack_scene(env, dx=0.0):
    objects = []
    heights = {"blue_block": 0.025, "green_block": 0.075, "red_block": 0.125}
    for i, cls in enumerate(ORDER):
        x = dx if cls == "red_block" else 0.0
        objects.append(
            {"id": i, "class": cls, "size": [0.05] * 3, "pose": [x, 0.05, heights[cls], 1, 0, 0, 0]}
        )
    return {"env_id": "SpotBlockStacking-v1", "objects": objects, "goal": {"order": list(ORDER)}}


@pytest.mark.sim
def test_goal_scene_succeeds_and_non_goal_does_not(env):
    env.reset(options={"scene": _stack_scene(env)})
    for _ in range(5):
        _, _, _, _, info = env.step(None)
    assert bool(info["success"][0])
    assert int(info["blocks_placed"][0]) == 3
    env.reset(
        options={"scene": _stack_scene(env, dx=0.03)}
    )  # top block 3 cm off in xy: resting but not aligned
    info = env.unwrapped.evaluate()
    assert not bool(info["success"][0])
    assert int(info["blocks_placed"][0]) == 2
    swapped = _stack_scene(env)
    swapped["goal"]["order"] = ["green_block", "red_block", "blue_block"]
    env.reset(options={"scene": swapped})
    assert not bool(env.unwrapped.evaluate()["success"][0])


@pytest.mark.sim
@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d["objects"][0].update({"class": "teapot"}), "unknown class 'teapot'"),
        (lambda d: d["objects"][0].update({"class": "green_block"}), "blocks of different colours"),
        (lambda d: d["objects"][1]["pose"].__setitem__(2, 0.11), "objects 0 .* and 1 .* overlap"),
        (lambda d: d.update(env_id="SpotTableBussing-v1"), "scene is for 'SpotTableBussing-v1'"),
        (lambda d: d["objects"][2].update(size=[0.06, 0.06, 0.06]), "blocks are 0.05 m cubes"),
        (
            lambda d: d["goal"].update(order=["red_block"]),
            "goal stacks must hold every block of the scene once",
        ),
        (lambda d: d["goal"].update(stacks=[["red_block"]]), "both 'order' .* and 'stacks'"),
    ],
)
def test_bad_scenes_are_rejected(env, edit, message):
    data = _stack_scene(env)
    edit(data)
    with pytest.raises(SceneError, match=message):
        env.reset(options={"scene": data})


def test_plan_length_sampler_matches_bfs():
    dist = block_samplers.plan_lengths((ORDER,))
    assert len(block_samplers.all_states(ORDER)) == len(dist) == 13
    assert max(dist.values()) == 4
    rng = np.random.default_rng(0)
    for length in (1, 2, 3, 4):
        s = block_samplers.sample_piles_with_length((ORDER,), length, rng)
        assert dist[s] == length
    # one move from the goal: the red block off the stack
    assert dist[frozenset([("blue_block", "green_block"), ("red_block",)])] == 1
    with pytest.raises(ValueError, match="no state with optimal plan length 7"):
        block_samplers.sample_piles_with_length((ORDER,), 7, rng)


@pytest.mark.parametrize("stacks", [(block_classes(4),), (block_classes(4)[:2], block_classes(4)[2:])])
def test_four_block_plan_lengths_are_exact(stacks):
    """Every pile state of four blocks (73 of them) has the length of a shortest plan: 0 at the goal and
    one more than its best successor everywhere else (Bellman's equation, which only the exact distances
    satisfy)."""
    blocks = tuple(c for st in stacks for c in st)
    dist = block_samplers.plan_lengths(stacks)
    assert set(dist) == block_samplers.all_states(blocks) and len(dist) == 73
    goal = block_samplers.goal_piles(stacks)
    assert dist[goal] == 0
    for state, d in dist.items():
        if state != goal:
            assert d == 1 + min(dist[n] for n in block_samplers.successors(state)), state
    assert block_samplers.max_plan_length(stacks) == (6 if len(stacks) == 1 else 5)
    rng = np.random.default_rng(1)
    for length in range(1, block_samplers.max_plan_length(stacks) + 1):
        assert dist[block_samplers.sample_piles_with_length(stacks, length, rng)] == length


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"num_blocks": 1}, "num_blocks must be from 2 to 8"),
        (
            {"num_blocks": 9},
            r"num_blocks must be from 2 to 8 \(the palette: red_block, .*pink_block\), got 9",
        ),
        ({"num_blocks": "4"}, "num_blocks must be an int, got '4'"),
        ({"num_blocks": 4.0}, "num_blocks must be an int, got 4.0"),
        ({"num_blocks": 4, "stack_order": ORDER}, "stack_order must be a permutation of"),
        ({"num_blocks": 4, "num_stacks": 5}, "num_stacks must be an int from 1 to num_blocks"),
        ({"num_blocks": 5, "sampler": "plan_length", "plan_length": 9}, "plan_length from 1 to 8"),
    ],
)
def test_bad_block_counts_give_a_clear_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_env("SpotBlockStacking", render_backend="none", obs_mode="state", **kwargs)


@pytest.mark.sim
def test_five_blocks_in_two_stacks_sample_judge_and_observe():
    e = make_env(
        "SpotBlockStacking",
        num_blocks=5,
        num_stacks=2,
        sampler="plan_length",
        plan_length=6,
        render_backend="none",
        obs_mode="state_dict",
    )
    try:
        obs, _ = e.reset(seed=3)
        scene = e.unwrapped.episode_scene()
        assert sorted(o.cls for o in scene.objects) == sorted(block_classes(5))
        assert scene.goal["stacks"] == [list(block_classes(5)[:3]), list(block_classes(5)[3:])]
        assert scene.meta["plan_length"] == 6 and not bool(e.unwrapped.evaluate()["success"][0])
        support = obs["extra"]["goal_support"][0].long().tolist()
        ids = {o.cls: o.id for o in scene.objects}
        assert support[ids["red_block"]] == ids["green_block"] and support[ids["blue_block"]] == -1
        assert support[ids["yellow_block"]] == ids["purple_block"] and support[ids["purple_block"]] == -1
        # the goal laid out: both stacks stand
        s = 0.05
        objects = []
        for x, stack in ((0.0, scene.goal["stacks"][0]), (0.15, scene.goal["stacks"][1])):
            for level, cls in enumerate(reversed(stack)):
                objects.append(
                    {
                        "id": ids[cls],
                        "class": cls,
                        "size": [s] * 3,
                        "pose": [x, 0, s / 2 + s * level, 1, 0, 0, 0],
                    }
                )
        done = {"env_id": "SpotBlockStacking-v1", "objects": objects, "goal": scene.goal}
        e.reset(options={"scene": done})
        for _ in range(5):
            *_, info = e.step(None)
        assert bool(info["success"][0]) and int(info["blocks_placed"][0]) == 5
    finally:
        e.close()


@pytest.mark.sim
def test_plan_length_env_sampler():
    e = make_env(
        "SpotBlockStacking", sampler="plan_length", plan_length=4, render_backend="none", obs_mode="state"
    )
    try:
        for seed in range(3):
            e.reset(seed=seed)
            scene = e.unwrapped.episode_scene()
            assert scene.meta["plan_length"] == 4
            assert not bool(e.unwrapped.evaluate()["success"][0])
    finally:
        e.close()


def test_paper_pile_sampler_statistics():
    rng = np.random.default_rng(0)
    counts = [len(block_samplers.sample_piles_paper(ORDER, rng)) for _ in range(2000)]
    # P(one stack) = 0.8^2 = 0.64 for three blocks
    assert abs(np.mean(np.array(counts) == 1) - 0.64) < 0.04
    centres = block_samplers.pile_centres(3, rng, (0.0, 0.0))
    for i in range(3):
        for j in range(i):
            d = np.abs(centres[i] - centres[j])
            assert d[0] > 0.1 or d[1] > 0.1


@pytest.mark.sim
def test_a_five_block_scene_plans(tmp_path):
    from spot_maniskill import plan

    e = make_env(
        "SpotBlockStacking",
        num_blocks=5,
        sampler="plan_length",
        plan_length=3,
        render_backend="none",
        obs_mode="state",
    )
    try:
        e.reset(seed=7)
        scene = e.unwrapped.episode_scene().save(tmp_path / "scene.json")
    finally:
        e.close()
    out = tmp_path / "plan"
    code = plan.main(["--env", "SpotBlockStacking", "--scene", str(scene), "--out", str(out)])
    summary = json.loads((out / "summary.json").read_text())
    assert code == 0 and summary["plan_found"] and len(summary["plan"]) == 3
