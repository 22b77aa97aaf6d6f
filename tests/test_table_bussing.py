"""SpotTableBussing-v1: scenes, sampling, segmentation, physics at reset and the success test."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import spot_maniskill  # noqa: F401  (registers the environments)
import spot_maniskill.assets
from spot_maniskill.observation import observe
from spot_maniskill.scene import Scene, SceneError, SceneObject
from spot_maniskill.tasks.table_bussing import samplers as bussing_samplers
from spot_maniskill.tasks.table_bussing import tableware
from spot_maniskill.tasks.table_bussing.config import ENV_ID, PLAN_LENGTHS, VARIANTS
from spot_maniskill.tasks.table_bussing.rules import ACCEPTS, ACCEPTS_NO_LID

SUITES = Path(spot_maniskill.assets.__file__).parent / "scenes" / "table_bussing"
MIN_POINTS = 100


@pytest.fixture(scope="module")
def env():
    e = gym.make(ENV_ID, obs_mode="pointcloud", sim_backend="cpu", render_backend="cpu")
    yield e
    e.close()


@pytest.fixture(scope="module")
def env_state():
    """No rendering: for tests that step the simulation (a pointcloud env renders 3 cameras per step)."""
    e = gym.make(ENV_ID, obs_mode="state", sim_backend="cpu", render_backend="none")
    yield e
    e.close()


@pytest.fixture(scope="module")
def env_bowls():
    e = gym.make(ENV_ID, variant="two_bowls", obs_mode="state", sim_backend="cpu", render_backend="none")
    yield e
    e.close()


@pytest.fixture(scope="module")
def env_seven():
    e = gym.make(ENV_ID, variant="seven_dishes", obs_mode="state", sim_backend="cpu", render_backend="none")
    yield e
    e.close()


def scene_from_towers(env, towers, seed: int = 0) -> Scene:
    base = env.unwrapped
    classes = tuple(base.object_class_names[i] for i in range(len(base.objects)))
    rng = np.random.default_rng(seed)
    poses = base.layout_towers(list(towers), classes, rng)
    objects = tuple(SceneObject(i, c, tableware.TABLEWARE[c].size, poses[i]) for i, c in enumerate(classes))
    return Scene(ENV_ID, objects, {"type": "stack_on_reference", "reference": 0}, {})


def with_object(scene: Scene, i: int, **changes) -> Scene:
    objects = list(scene.objects)
    objects[i] = dataclasses.replace(objects[i], **changes)
    return dataclasses.replace(scene, objects=tuple(objects))


@pytest.mark.sim
def test_env_creates(env):
    base = env.unwrapped
    assert [base.object_class_names[i] for i in range(4)] == list(VARIANTS["two_plates"])
    assert len(base.objects) == 4
    assert base.episode_scene().meta["plan_length"] in (2, 3, 4, 5)


@pytest.mark.sim
def test_dishes_cap_their_depenetration_velocity(env):
    """A pinch on a seam between two wedge hulls threw a bowl off the table unless PhysX's depenetration
    velocity is capped (`TablewareSpec.max_depenetration_velocity`)."""
    import sapien

    base = env.unwrapped
    for i, actor in enumerate(base.objects):
        spec = tableware.TABLEWARE[base.object_class_names[i]]
        for obj in actor._objs:
            body = obj.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
            assert body.max_depenetration_velocity == pytest.approx(spec.max_depenetration_velocity)
            assert spec.max_depenetration_velocity < 10.0


# A rim-pinch descent recorded in a seven-dish episode: the fingers pre-shaped for the pinch, the inner
# fingertip 1.4 cm inside the cup's lip and touching nothing.
KICK_QPOS = [-0.05648, 0.46526, 0.11501, -2.14521, -0.09948, 2.60336, 2.42459, 0.01625, 0.01625]
KICK_ACTION = [-0.05499, 0.47663, 0.11313, -2.14328, -0.10229, 2.61493, 2.42651, 0.04988]
KICK_CUP_POSE = (-0.08389, 0.03395, 0.0425, -0.1974, 0.0, 0.0, 0.98032)


def _env_at_scene(variant: str, poses, contact_offset: float | None):
    """A state-obs env reset into the scene of ``variant``'s classes at ``poses``, at ``contact_offset``
    (None: the task's)."""
    objects = [
        SceneObject(i, c, tableware.TABLEWARE[c].size, p)
        for i, (c, p) in enumerate(zip(VARIANTS[variant], poses))
    ]
    sim = (
        {} if contact_offset is None else {"sim_config": {"scene_config": {"contact_offset": contact_offset}}}
    )
    e = gym.make(
        ENV_ID,
        variant=variant,
        obs_mode="state",
        control_mode="pd_joint_pos",
        sim_backend="cpu",
        render_backend="none",
        **sim,
    )
    e.reset(
        seed=0,
        options={"scene": Scene(ENV_ID, tuple(objects), {"type": "stack_on_reference", "reference": 0}, {})},
    )
    return e


@pytest.mark.sim
@pytest.mark.parametrize("contact_offset, kicked", [(None, False), (0.02, True)])
def test_fingers_near_a_cup_lip_do_not_kick_it(contact_offset, kicked):
    """At ManiSkill's 2 cm contact offset the descending fingers push the cup 3 cm before touching it; at the
    task's default (`TableBussingConfig.contact_offset`) it stays put."""
    poses = [
        (-0.2, -0.2, 0.015, 1, 0, 0, 0),
        (0.05, -0.2, 0.015, 1, 0, 0, 0),
        (-0.2, 0.2, 0.0325, 1, 0, 0, 0),
        KICK_CUP_POSE,
    ]
    e = _env_at_scene("two_plates", poses, contact_offset)
    try:
        base = e.unwrapped
        base.agent.robot.set_qpos(torch.tensor([KICK_QPOS]))
        start = base.object_poses()[0, 3, :3].clone()
        for _ in range(3):
            e.step(torch.tensor([KICK_ACTION]))
        moved = torch.linalg.norm(base.object_poses()[0, 3, :3] - start).item()
    finally:
        e.close()
    assert (moved > 0.01) if kicked else (moved < 0.001), f"cup moved {moved * 1000:.1f} mm"


SEVEN_HIGH_TOWER = (  # plates, bowls, cups on the reference plate, at their rest heights (`layout_towers`)
    (0.12403, 0.15793, 0.015, 0.99996, 0.0, 0.0, 0.0086),
    (0.12403, 0.15793, 0.03901, -0.90132, 0.0, 0.0, 0.43314),
    (0.12403, 0.15793, 0.06302, 0.99444, 0.0, 0.0, 0.10532),
    (0.12403, 0.15793, 0.08702, -0.6605, 0.0, 0.0, 0.75083),
    (0.12403, 0.15793, 0.12098, 0.85156, 0.0, 0.0, 0.52425),
    (0.12403, 0.15793, 0.13748, -0.90903, 0.0, 0.0, 0.41672),
    (0.12403, 0.15793, 0.18624, -0.12989, 0.0, 0.0, 0.99153),
)


@pytest.mark.sim
@pytest.mark.parametrize("contact_offset, at_rest", [(None, True), (0.005, False)])
def test_a_seven_high_tower_comes_to_rest(contact_offset, at_rest):
    """The goal of seven dishes, every one stacked on the reference plate, is static after 4 s with the arm
    held still at the task's contact offset; at 5 mm its top cup is still rocking."""
    e = _env_at_scene("seven_dishes", SEVEN_HIGH_TOWER, contact_offset)
    try:
        base = e.unwrapped
        hold = torch.cat([base.agent.robot.get_qpos()[0, :7], torch.ones(1)])
        for _ in range(80):  # 4 s
            e.step(hold[None])
        info = base.evaluate()
    finally:
        e.close()
    assert bool(info["objects_on_reference"][0] == 6)
    assert bool(info["is_static"][0]) == at_rest
    assert bool(info["success"][0]) == at_rest


@pytest.mark.sim
def test_reset_is_deterministic_by_seed(env):
    base = env.unwrapped
    env.reset(seed=11)
    a = base.episode_scene().to_dict()
    pa = base.object_poses().clone()
    env.reset(seed=11)
    assert base.episode_scene().to_dict() == a
    assert torch.allclose(base.object_poses(), pa)
    env.reset(seed=12)
    assert base.episode_scene().to_dict()["objects"] != a["objects"]


@pytest.mark.sim
@pytest.mark.parametrize("length", [2, 3, 4, 5])
def test_objects_visible_and_segmented(env, length):
    base = env.unwrapped
    env.reset(seed=0, options={"scene": SUITES / "two_plates" / f"len{length}" / "000.json"})
    cloud = observe(env)
    poses = base.object_poses()[0].numpy()
    for i, cls in base.object_class_names.items():
        pts = cloud.points[cloud.object_ids == i]
        assert len(pts) >= MIN_POINTS, f"{cls} {i} has {len(pts)} points"
        spec = tableware.TABLEWARE[cls]
        # every point lies inside the object's bounding cylinder: segmentation maps to the right actor
        assert np.all(np.linalg.norm(pts[:, :2] - poses[i, :2], axis=1) < spec.outer_radius + 0.005)
        assert np.all(np.abs(pts[:, 2] - poses[i, 2]) < spec.height / 2 + 0.005)


@pytest.mark.sim
def test_nested_cup_and_lidded_bowl_visible(env):
    """The hardest occlusions: a cup in a bowl on a plate, and a bowl under a plate lying on it."""
    for towers in ([(0, 1, 2, 3)], [(1, 2, 0), (3,)]):
        env.reset(seed=0, options={"scene": scene_from_towers(env, towers)})
        cloud = observe(env)
        counts = [int((cloud.object_ids == i).sum()) for i in range(4)]
        assert min(counts) >= MIN_POINTS, (towers, counts)


@pytest.mark.sim
@pytest.mark.parametrize("length", [2, 3, 4, 5])
def test_settles_without_drift(env_state, length):
    env, base = env_state, env_state.unwrapped
    env.reset(seed=0, options={"scene": SUITES / "two_plates" / f"len{length}" / "000.json"})
    p0 = base.object_poses().clone()
    for _ in range(50):
        env.step(None)
    p1 = base.object_poses()
    assert torch.max(torch.abs(p1[..., 2] - p0[..., 2])).item() < 0.005
    assert torch.max(torch.linalg.norm(p1[..., :2] - p0[..., :2], axis=-1)).item() < 0.005


@pytest.mark.sim
def test_scene_round_trip(env_state, tmp_path):
    env, base = env_state, env_state.unwrapped
    env.reset(seed=5)
    for _ in range(5):
        env.step(None)
    scene = base.current_scene()
    path = scene.save(tmp_path / "scene.json")
    env.reset(seed=99, options={"scene": path})
    got = base.object_poses()[0].numpy()
    want = np.array([o.pose for o in scene.objects])
    np.testing.assert_allclose(got, want, atol=1e-5)
    assert base.episode_scene().meta == scene.meta


@pytest.mark.sim
def test_goal_scene_succeeds_and_others_fail(env_state):
    env, base = env_state, env_state.unwrapped
    env.reset(seed=0, options={"scene": scene_from_towers(env, [(0, 1, 2, 3)])})
    for _ in range(10):
        env.step(None)
    info = base.evaluate()
    assert bool(info["success"]) and int(info["objects_on_reference"]) == 3
    # the other goal tower: the second plate lies on the bowl like a lid, the cup on it
    env.reset(seed=0, options={"scene": scene_from_towers(env, [(0, 2, 1, 3)])})
    assert bool(base.evaluate()["success"])
    # the same tower on the other plate: everything is stacked, but not on the reference
    env.reset(seed=0, options={"scene": scene_from_towers(env, [(1, 0, 2, 3)])})
    assert not bool(base.evaluate()["success"])
    env.reset(seed=0, options={"scene": SUITES / "two_plates" / "len2" / "000.json"})
    assert not bool(base.evaluate()["success"])


@pytest.mark.sim
def test_bad_scenes_rejected(env):
    base = env.unwrapped
    good = scene_from_towers(env, [(0, 2, 3), (1,)])
    base.validate_scene(good)  # a cup in a bowl on a plate is nested, not overlapping
    cases = [
        (with_object(good, 3, cls="saucer"), "unknown class"),
        (dataclasses.replace(good, env_id="SpotBlockStacking-v1"), "is for"),
        (with_object(good, 1, pose=good.objects[0].pose), "overlap"),
        (
            with_object(
                good,
                3,
                pose=(*good.objects[3].pose[:2], good.objects[3].pose[2] - 0.01, *good.objects[3].pose[3:]),
            ),
            "overlap",
        ),
        (with_object(good, 1, cls="cup", size=tableware.CUP.size), "matches no variant"),
        (
            with_object(
                good,
                3,
                pose=(*good.objects[3].pose[:2], good.objects[3].pose[2] + 0.05, *good.objects[3].pose[3:]),
            ),
            "floats",
        ),
        (dataclasses.replace(good, goal={"type": "stack_on_reference", "reference": 2}), "reference"),
        (with_object(good, 2, size=(0.1, 0.1, 0.05)), "size"),
    ]
    for scene, message in cases:
        with pytest.raises(SceneError, match=message):
            base.validate_scene(scene)
    with pytest.raises(SceneError, match="overlap"):
        env.reset(options={"scene": cases[2][0]})


@pytest.mark.sim
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_plan_length_sampler(env, env_bowls, env_seven, variant):
    base = {"two_plates": env, "two_bowls": env_bowls, "seven_dishes": env_seven}[variant].unwrapped
    classes = VARIANTS[variant]
    for length in (2, 3, 4, 5) if len(classes) == 4 else (2, 7, 12):
        for k in range(3):
            scene = base.sample_scene(np.random.default_rng([k, length]), plan_length=length)
            towers = frozenset(tuple(t) for t in scene.meta["towers"])
            assert scene.meta["plan_length"] == length
            assert bussing_samplers.plan_lengths(classes, 0)[towers] == length
            base.validate_scene(scene)


def test_symbolic_model():
    for classes in VARIANTS.values():
        dist = bussing_samplers.plan_lengths(classes, 0)
        assert set(range(2, 6)) <= set(dist.values())
        state = next(s for s, d in dist.items() if d == 5)
        plan = bussing_samplers.optimal_plan(state, classes, 0)
        assert len(plan) == 6 and bussing_samplers.is_goal(plan[-1], 0, len(classes))
    # without the plate-on-bowl "lid" the two-bowl variant has no 5-step state
    no_lid = bussing_samplers.plan_lengths(VARIANTS["two_bowls"], 0, ACCEPTS_NO_LID)
    assert max(no_lid.values()) == 4
    for variant, lengths in PLAN_LENGTHS.items():
        assert set(lengths) <= set(bussing_samplers.plan_lengths(VARIANTS[variant], 0).values())
    # seven dishes: only stacked cups let both onto the reference (a cup carries nothing else)
    seven = VARIANTS["seven_dishes"]
    assert max(bussing_samplers.plan_lengths(seven, 0).values()) == 12
    assert all(
        t[-2:] == (5, 6) or t[-2:] == (6, 5) for g in bussing_samplers.goal_states(seven, 0) for t in g
    )
    with pytest.raises(ValueError, match="no goal tower"):
        bussing_samplers.plan_lengths(seven, 0, ACCEPTS - {("cup", "cup")})


@pytest.mark.sim
def test_plan_length_env_kwarg():
    e = gym.make(ENV_ID, sampler="plan_length", plan_length=3, obs_mode="state", render_backend="none")
    try:
        for seed in range(3):
            e.reset(seed=seed)
            assert e.unwrapped.episode_scene().meta["plan_length"] == 3
    finally:
        e.close()
    with pytest.raises(ValueError, match="variant"):
        gym.make(ENV_ID, variant="three_cups", obs_mode="state", render_backend="none")


@pytest.mark.sim
def test_two_bowls_variant(env_bowls):
    base = env_bowls.unwrapped
    assert [base.object_class_names[i] for i in range(4)] == list(VARIANTS["two_bowls"])
    env_bowls.reset(seed=0, options={"scene": SUITES / "two_bowls" / "len5" / "000.json"})
    p0 = base.object_poses().clone()
    for _ in range(50):
        env_bowls.step(None)
    assert torch.max(torch.abs(base.object_poses()[..., 2] - p0[..., 2])).item() < 0.005
    env_bowls.reset(seed=0, options={"scene": scene_from_towers(env_bowls, [(0, 1, 2, 3)])})
    assert bool(base.evaluate()["success"])
    # a scene of the other variant is other geometry: the env reconfigures and adopts that variant
    env_bowls.reset(options={"scene": SUITES / "two_plates" / "len2" / "000.json"})
    assert base.variant == "two_plates"
    assert sorted(base.object_class_names.values()) == sorted(VARIANTS["two_plates"])
    bad = Scene.load(SUITES / "two_plates" / "len2" / "000.json").to_dict()
    bad["objects"][2]["class"] = "cup"
    bad["objects"][2]["size"] = list(bad["objects"][3]["size"])
    with pytest.raises(SceneError, match="matches no variant"):
        env_bowls.reset(options={"scene": bad})


@pytest.mark.sim
def test_seven_dishes_rest_still_and_their_goal_tower_succeeds(env_seven):
    """Three plates, two bowls and two stacked cups: every dish at its rest height, nothing drops at reset,
    and the seven-high tower on the reference plate (the cups one on the other) is a success."""
    base = env_seven.unwrapped
    for towers in ([(0, 1, 2, 3, 4, 5, 6)], [(0, 3, 5, 6), (1,), (2, 4)]):
        env_seven.reset(seed=0, options={"scene": scene_from_towers(env_seven, towers)})
        p0 = base.object_poses().clone()
        for _ in range(50):
            env_seven.step(None)
        assert torch.max(torch.abs(base.object_poses()[..., :3] - p0[..., :3])).item() < 0.005
        ev = base.evaluate()
        assert int(ev["objects_on_reference"]) == (6 if len(towers) == 1 else 3)
        assert bool(ev["success"]) == (len(towers) == 1)
    cup_on_cup = base.object_poses()[0, 6, 2] - base.object_poses()[0, 5, 2]
    assert abs(cup_on_cup.item() - tableware.rest_offset(tableware.CUP, tableware.CUP)) < 0.003


def test_suites_complete():
    for variant in VARIANTS:
        for length in PLAN_LENGTHS[variant]:
            files = sorted((SUITES / variant / f"len{length}").glob("*.json"))
            assert len(files) == 5
            assert all(Scene.load(f).meta["plan_length"] == length for f in files)


def test_baked_meshes_match_specs():
    for spec in tableware.TABLEWARE.values():
        visual, pieces = tableware.mesh_files(spec)
        assert visual.is_file() and len(pieces) == 1 + 2 * spec.n_wedges


@pytest.mark.sim
def test_default_mde_scores_moving_a_loaded_plate_high(env):
    """The same move of plate#1 onto plate#0: free, carrying the cup, carrying the bowl with the cup in it,
    scored by the default MDE (trained on carried-load labels); the MDE trained on labels that left
    the load behind (`mde_teleport.pt`, `--deviation teleport`) does not tell them apart."""
    from spot_maniskill import se3
    from spot_maniskill.learning.loading import load_deviation_estimator

    mde = load_deviation_estimator(ENV_ID)
    old = load_deviation_estimator(ENV_ID, "mde_teleport")
    scores, old_scores = {}, {}
    for name, towers in (
        ("free", [(0,), (1,), (2,), (3,)]),
        ("cup", [(0,), (1, 3), (2,)]),
        ("bowl+cup", [(0,), (1, 2, 3)]),
    ):
        env.reset(seed=0, options={"scene": scene_from_towers(env, towers)})
        cloud = observe(env)
        shift = cloud.object_points(0).mean(0) - cloud.object_points(1).mean(0)
        T = se3.make_transform(translation=[shift[0], shift[1], 0.03])
        scores[name] = float(mde.deviations(cloud, [(1, T)])[0])
        old_scores[name] = float(old.deviations(cloud, [(1, T)])[0])
    assert scores["free"] < 0.2 < 0.5 < min(scores["cup"], scores["bowl+cup"]), scores
    assert old_scores["free"] > min(old_scores["cup"], old_scores["bowl+cup"]), old_scores
