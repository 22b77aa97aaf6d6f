"""Setting a lying dish upright (`execution.righting`): the estimate from a synthetic partial cloud, the body
grasp and the upright transform, and in the simulator a cup laid on its side and set upright again by the
executor. Simulator poses build the scene and judge it only."""

import json

import numpy as np
import pytest
import sapien

from spot_maniskill import se3
from spot_maniskill.envs import make_env
from spot_maniskill.execution import StepExecutor, cheap_steps, render_cloud
from spot_maniskill.execution.drive import drive
from spot_maniskill.execution.righting import (
    RightingConfig,
    body_grasps,
    estimate_lying,
    estimate_upside_down,
    flip_grasps,
    flip_transform,
    upright_transforms,
)
from spot_maniskill.robot import PANDA_BASE
from spot_maniskill.tasks.table_bussing.tableware import BOWL, CUP, PLATE

ROBOT_XY = PANDA_BASE[:2]


def dish_surface(spec, n: int = 4000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points and outward normals on a dish's outer wall and foot, in its frame (foot at z = 0, axis +z)."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.0, spec.height, n)
    flare = spec.height - spec.lip_height
    r = np.where(
        z < flare, spec.base_radius + (spec.outer_radius - spec.base_radius) * z / flare, spec.outer_radius
    )
    a = rng.uniform(0, 2 * np.pi, n)
    slope = np.where(z < flare, -(spec.outer_radius - spec.base_radius) / flare, 0.0)
    pts = np.column_stack([r * np.cos(a), r * np.sin(a), z])
    nrm = np.column_stack([np.cos(a), np.sin(a), slope])
    rf = spec.base_radius * np.sqrt(rng.uniform(0, 1, n // 8))
    af = rng.uniform(0, 2 * np.pi, n // 8)
    foot = np.column_stack([rf * np.cos(af), rf * np.sin(af), np.zeros_like(rf)])
    pts = np.concatenate([pts, foot])
    nrm = np.concatenate([nrm, np.tile([0.0, 0.0, -1.0], (len(foot), 1))])
    return pts, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def seen_from_above(pose: np.ndarray, spec) -> np.ndarray:
    """The dish at ``pose`` (world 4x4 of its foot frame), points whose outward normal faces up or sideways."""
    pts, nrm = dish_surface(spec)
    keep = (nrm @ pose[:3, :3].T)[:, 2] > -0.2
    return se3.apply(pose, pts[keep])


def lying_pose(yaw: float, xy=(0.05, 0.1), spec=CUP) -> np.ndarray:
    """A cone-shaped dish lying on its flare: the axis rises towards the lip by the flare's half angle."""
    half = np.arctan2(spec.outer_radius - spec.base_radius, spec.height - spec.lip_height)
    z = np.array([np.cos(half) * np.cos(yaw), np.cos(half) * np.sin(yaw), np.sin(half)])
    x = np.array([0.0, 0.0, 1.0]) - z[2] * z
    x /= np.linalg.norm(x)
    pose = se3.make_transform(np.stack([x, np.cross(z, x), z], axis=1), [xy[0], xy[1], 0.0])
    pts = se3.apply(pose, dish_surface(spec)[0])
    pose[2, 3] -= pts[:, 2].min()
    return pose


@pytest.mark.parametrize("yaw", [0.3, 2.0, -2.6])
def test_a_lying_cup_gives_its_axis_foot_and_open_end(yaw):
    pose = lying_pose(yaw)
    est = estimate_lying(seen_from_above(pose, CUP))
    assert est is not None
    axis, foot = pose[:3, 2], pose[:3, 3]
    assert np.degrees(np.arccos(np.clip(est.axis @ axis, -1, 1))) < 3.0  # the open end, not the foot
    assert np.linalg.norm(est.foot - foot) < 0.006
    assert abs(est.length - CUP.height) < 0.006
    assert abs(est.support_z) < 0.002


@pytest.mark.parametrize("spec", [PLATE, BOWL, CUP])
def test_upright_dishes_are_not_lying(spec):
    assert estimate_lying(seen_from_above(se3.make_transform(translation=[0.0, 0.1, 0.0]), spec)) is None


def test_the_body_grasps_close_across_the_body_and_the_transform_stands_the_cup_on_its_foot():
    config = RightingConfig()
    pose = lying_pose(1.1)
    pts = seen_from_above(pose, CUP)
    est = estimate_lying(pts, config)
    grasps = body_grasps(pts, est, config)
    assert [g.info["roll_deg"] for g in grasps] == list(config.rolls_deg) and config.rolls_deg[0] == 0.0
    s = config.body_fraction * est.length
    r = CUP.base_radius + (CUP.outer_radius - CUP.base_radius) * s / (CUP.height - CUP.lip_height)
    on_axis = pose[:3, 3] + s * pose[:3, 2]
    for g, roll in zip(grasps, config.rolls_deg):
        closing, approach = g.tcp[:3, 1], g.tcp[:3, 2]
        assert abs(closing @ est.axis) < 1e-6  # across the body
        assert abs(abs(closing @ est.up) - np.sin(np.deg2rad(abs(roll)))) < 1e-6  # rolled about the axis
        assert roll != 0.0 or abs(closing[2]) < 1e-6  # the unrolled grasp closes horizontally
        assert abs(g.width - 2 * r) < 0.004
        assert np.linalg.norm(g.tcp[:3, 3] - on_axis) < 0.006
        expected = np.cos(np.deg2rad(roll)) * np.cos(np.deg2rad(config.lean_deg))
        assert abs(approach @ -est.up - expected) < 1e-6  # down onto the body, rolled and leaned
        assert approach[2] < -0.7  # from above
    for k, U in enumerate(upright_transforms(est, ROBOT_XY, config)):
        after = U @ pose
        assert after[2, 2] > np.cos(np.deg2rad(3.0))  # upright
        assert abs(after[2, 3] - (est.support_z + config.drop)) < 0.006  # the foot just above the support
        for g in grasps:
            place = U @ g.tcp
            assert abs(place[2, 2]) < np.sin(np.deg2rad(config.lean_deg) + 0.05)  # the hand nearly horizontal
        if k == 0:  # the unrolled grasp's fingers point away from the robot
            away = after[:2, 3] - ROBOT_XY
            place = U @ grasps[0].tcp
            assert place[:2, 2] @ away / np.linalg.norm(away) > 0.95


UPSIDE_DOWN = se3.make_transform(np.diag([1.0, -1.0, -1.0]), [0.05, 0.1, CUP.height])


@pytest.mark.parametrize(
    "pose, spec, expected",
    [
        (UPSIDE_DOWN, CUP, True),
        (se3.make_transform(translation=[0.05, 0.1, 0.0]), CUP, False),
        (se3.make_transform(translation=[0.05, 0.1, 0.0]), BOWL, False),
        (se3.make_transform(translation=[0.05, 0.1, 0.0]), PLATE, False),
    ],
)
def test_a_cup_on_its_rim_is_upside_down_and_upright_dishes_are_not(pose, spec, expected):
    est = estimate_upside_down(seen_from_above(pose, spec))
    assert (est is not None) == expected
    if expected:
        np.testing.assert_allclose(est.centre, pose[:2, 3], atol=0.003)
        assert abs(est.top_z - CUP.height) < 0.002 and abs(est.support_z) < 0.002


def test_the_flip_grasps_hold_the_cup_level_and_the_half_turn_stands_it_on_its_foot():
    config = RightingConfig()
    pts = seen_from_above(UPSIDE_DOWN, CUP)
    est = estimate_upside_down(pts, config)
    grasps = flip_grasps(pts, est, ROBOT_XY, config)
    assert [g.info["yaw_deg"] for g in grasps] == list(config.flip_yaws_deg)
    away = UPSIDE_DOWN[:2, 3] - ROBOT_XY
    for g in grasps:
        approach, closing = g.tcp[:3, 2], g.tcp[:3, 1]
        assert abs(approach[2]) < 1e-9 and abs(closing[2]) < 1e-9  # the hand horizontal
        assert approach[:2] @ away > 0  # pointing away from the robot
        assert abs(g.tcp[2, 3] - config.flip_height_fraction * CUP.height) < 0.003
        U = flip_transform(est, g, config)
        after = U @ UPSIDE_DOWN
        assert after[2, 2] > 1 - 1e-9  # upright
        np.testing.assert_allclose(after[:3, 3], [*UPSIDE_DOWN[:2, 3], config.drop], atol=0.003)  # foot down
        np.testing.assert_allclose((U @ g.tcp)[:3, 2], approach, atol=1e-9)  # turned about the approach
    assert grasps[0].tcp[:2, 2] @ away / np.linalg.norm(away) > 0.99


def test_a_cup_too_wide_for_the_gripper_has_no_body_grasp():
    import dataclasses

    from spot_maniskill.execution.grasps import GraspError

    mug = dataclasses.replace(CUP, outer_radius=0.05, base_radius=0.04)
    pts = seen_from_above(lying_pose(0.4, spec=mug), mug)
    est = estimate_lying(pts)
    assert est is not None
    with pytest.raises(GraspError, match="wider than the open gripper"):
        body_grasps(pts, est)


LYING = se3.rot_z(3.0) @ np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
ON_ITS_RIM = se3.rot_z(0.4) @ np.diag([1.0, -1.0, -1.0])


@pytest.fixture(scope="module")
def bussing():
    scene = json.loads(open("assets/scenes/table_bussing/two_bowls/len2/000.json").read())
    env = make_env("SpotTableBussing", control_mode="pd_joint_pos")
    yield env, scene, next(o["id"] for o in scene["objects"] if o["class"] == "cup")
    env.close()


def _fallen_cup(bussing, xy: tuple[float, float], rotation: np.ndarray, z: float):
    """The scene reset, its cup put down at ``xy`` turned by ``rotation`` (3x3), its centre ``z`` up, and let
    settle; (the table bussing executor, the rendered cloud)."""
    env, scene, cup = bussing
    env.reset(seed=0, options={"scene": json.dumps(scene)})
    env.unwrapped.objects[cup].set_pose(sapien.Pose([*xy, z], se3.matrix_to_quat(rotation)))
    ex = StepExecutor(env)
    with cheap_steps(env):
        for _ in range(30):
            env.step(ex.hold_action())
        return ex, render_cloud(env)


def _right(env, ex, cloud, cup):
    """Run the executor's step for ``cup`` (any target: a fallen dish is set upright instead) and let settle."""
    with cheap_steps(env):
        result, _, _ = drive(env, ex.step_actions(cloud, cup, np.eye(4)))
        for _ in range(20):
            env.step(ex.hold_action())
    return result


def _standing(env, cup) -> bool:
    """The simulator's pose of the cup: upright within 5 deg, on the table."""
    final = se3.pose_to_matrix(env.unwrapped.object_poses()[0, cup].numpy())
    return (
        np.degrees(np.arccos(np.clip(final[2, 2], -1, 1))) < 5.0 and abs(final[2, 3] - CUP.height / 2) < 0.005
    )


@pytest.mark.sim
def test_the_executor_sets_a_lying_cup_upright_instead_of_the_step(bussing):
    """A cup laid on its side on the table: the step is not executed; the cup is grasped across its body,
    turned upright in the hand and put down where it lay (reason "righted"); the planner's reachability
    check lets its steps through. Judged by the simulator's pose of the cup. A cup the cameras no longer
    see afterwards is "off_target", not "righted"."""
    env, _, cup = bussing
    ex, cloud = _fallen_cup(bussing, (0.12, -0.2), LYING, 0.045)
    assert ex.config.right_lying  # table bussing's executor
    assert ex.lying("cup", cloud.object_points(cup)) is not None
    assert ex.reachable(cloud, cup, se3.make_transform(translation=[5.0, 0.0, 0.0]))
    result = _right(env, ex, cloud, cup)
    assert result.reason == "righted" and not result.ok, result.to_dict()
    assert result.grasp["kind"] == "body"
    assert _standing(env, cup)
    assert ex.lying("cup", render_cloud(env).object_points(cup)) is None

    # the same again, but the cameras lose the cup (thrown out of view): not reported as righted
    ex, cloud = _fallen_cup(bussing, (0.12, -0.2), LYING, 0.045)
    ex.observe = lambda: cloud.select(cloud.object_ids != cup)
    result = _right(env, ex, cloud, cup)
    assert result.reason == "off_target" and result.grasp["kind"] == "body", result.to_dict()


@pytest.mark.sim
def test_the_executor_turns_an_upside_down_cup_over_instead_of_the_step(bussing):
    """A cup standing on its rim: gripped across its body with the hand horizontal, turned half a turn about
    the approach and put down where it stood (reason "righted"). Judged by the simulator's pose of the cup."""
    env, _, cup = bussing
    ex, cloud = _fallen_cup(bussing, (-0.05, 0.22), ON_ITS_RIM, CUP.height / 2 + 0.003)
    assert ex.lying("cup", cloud.object_points(cup)) is None
    assert ex.upside_down("cup", cloud.object_points(cup)) is not None
    result = _right(env, ex, cloud, cup)
    assert result.reason == "righted" and not result.ok, result.to_dict()
    assert result.grasp["kind"] == "body" and "yaw_deg" in result.grasp
    assert _standing(env, cup)
    assert ex.upside_down("cup", render_cloud(env).object_points(cup)) is None
