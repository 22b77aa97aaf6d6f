"""Plan execution: point-cloud grasps, one pick-and-place step with the motion planner, failure reports,
closed-loop replanning, SPOT as a step-by-step policy. Simulator poses are read only to judge."""

import dataclasses
import itertools

import numpy as np
import pytest
import sapien

from spot_maniskill import se3
from spot_maniskill.envs import make_env
from spot_maniskill.execution import (
    SpotPolicy,
    StepExecutor,
    cheap_steps,
    execute_plan,
    execute_step,
    grasp_candidates,
    plan_from_actions,
    render_cloud,
)
from spot_maniskill.execution.closed_loop import object_deviations
from spot_maniskill.execution.grasps import (
    GraspConfig,
    GraspError,
    closing_yaw,
    estimate_block,
    estimate_dish,
    min_area_rectangle,
)

RED, GREEN, BLUE = 0, 1, 2
EXTRA_YAW = np.deg2rad(30.0)


@pytest.fixture(scope="module")
def env():
    # plan_length=1: red alone on the table, green on blue; the one move is red onto green
    e = make_env("SpotBlockStacking", control_mode="pd_joint_pos", sampler="plan_length", plan_length=1)
    yield e
    e.close()


@pytest.fixture(scope="module")
def packing():
    e = make_env("SpotConstrainedPacking", control_mode="pd_joint_pos")
    yield e
    e.close()


@pytest.fixture(scope="module")
def executor(env):
    env.reset(seed=0)
    return StepExecutor(env)


def _yaw_mod90(a):
    return float(se3.wrap_angle(np.asarray(a) * 4) / 4)


def _pose(env, oid):
    return se3.pose_to_matrix(env.unwrapped.object_poses()[0, oid].numpy())


def stack_transform(cloud, src=RED, dst=GREEN, extra_yaw=0.0):
    """T (from the cloud only) putting ``src`` on top of ``dst``, yaw-aligned plus ``extra_yaw``."""
    es, ed = estimate_block(cloud.object_points(src)), estimate_block(cloud.object_points(dst))
    dyaw = _yaw_mod90(ed.yaw - es.yaw) + extra_yaw
    t = np.array([ed.centre[0], ed.centre[1], ed.top + (es.top - es.bottom) / 2]) - es.centre
    return se3.yaw_about(es.centre, dyaw, t)


def free_spot_transform(cloud, src=RED, distance=0.12):
    """T sliding ``src`` along the table to a free spot ``distance`` away (from the cloud only)."""
    c = estimate_block(cloud.object_points(src)).centre
    others = [estimate_block(cloud.object_points(o)).centre for o in cloud.movable_ids if o != src]
    for a in np.linspace(0, 2 * np.pi, 16, endpoint=False):
        p = c[:2] + distance * np.array([np.cos(a), np.sin(a)])
        if -0.2 < p[0] < 0.15 and abs(p[1]) < 0.2 and all(np.linalg.norm(p - o[:2]) > 0.1 for o in others):
            return se3.make_transform(translation=[p[0] - c[0], p[1] - c[1], 0.0])
    raise AssertionError("no free spot")


# --- grasps ---------------------------------------------------------------------------------------------
def test_min_area_rectangle_recovers_a_rotated_rectangle():
    rng = np.random.default_rng(0)
    xy = rng.uniform([-0.03, -0.02], [0.03, 0.02], size=(400, 2))
    a = np.deg2rad(27.0)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    yaw, centre, sides = min_area_rectangle(xy @ R.T + [0.1, -0.05])
    assert abs(np.rad2deg(_yaw_mod90(yaw - a))) < 1.0
    np.testing.assert_allclose(centre, [0.1, -0.05], atol=2e-3)
    np.testing.assert_allclose(sorted(sides), [0.04, 0.06], atol=3e-3)


@pytest.mark.sim
def test_block_grasp_from_rendered_cloud_recovers_yaw_and_centre(env):
    for seed in (0, 1, 2):
        env.reset(seed=seed)
        cloud = render_cloud(env)
        for oid in cloud.movable_ids:
            pose = _pose(env, oid)
            est = estimate_block(cloud.object_points(oid))
            assert abs(np.rad2deg(_yaw_mod90(est.yaw - se3.yaw_of(pose)))) < 3.0, (seed, oid)
            assert np.linalg.norm(est.centre - pose[:3, 3]) < 0.01, (seed, oid)
            assert abs(est.top - (pose[2, 3] + 0.025)) < 0.005
            grasps = grasp_candidates(cloud.classes[oid], cloud.object_points(oid), current_tcp=None)
            assert len(grasps) == 4  # both sides of a cube, each with its 180 deg twin
            for g in grasps:
                assert abs(np.rad2deg(_yaw_mod90(g.closing_yaw - se3.yaw_of(pose)))) < 3.0
                np.testing.assert_allclose(g.tcp[:3, 2], [0, 0, -1], atol=1e-9)  # top-down
                # 2.5 cm below the top, capped at half the visible height
                assert est.top - 0.025 - 1e-9 <= g.tcp[2, 3] <= est.top - 0.02
                assert 0.045 < g.width < 0.056


def test_grasp_candidates_prefer_the_wrist_yaw_and_reject_wide_objects():
    rng = np.random.default_rng(1)
    pts = np.column_stack(
        [rng.uniform(-0.025, 0.025, 300), rng.uniform(-0.02, 0.02, 300), rng.uniform(0, 0.05, 300)]
    )
    tcp = se3.make_transform(se3.rot_z(0.0) @ np.diag([1.0, -1.0, -1.0]))  # closing yaw -90 deg
    grasps = grasp_candidates("red_block", pts, current_tcp=tcp)
    # the shorter side (4 cm, along y) first; of its twins the one nearest -90 deg
    assert abs(grasps[0].width - 0.04) < 3e-3
    assert abs(np.rad2deg(se3.wrap_angle(grasps[0].closing_yaw - closing_yaw(tcp)))) < 1.0
    assert abs(np.rad2deg(se3.wrap_angle(grasps[1].closing_yaw - grasps[0].closing_yaw))) == pytest.approx(
        180, abs=1e-6
    )
    wide = pts * [3.0, 3.0, 1.0]
    with pytest.raises(GraspError):
        grasp_candidates("red_block", wide)
    with pytest.raises(GraspError):
        grasp_candidates("teapot", pts)


def test_rim_grasp_pinches_the_far_side_below_the_rim_top():
    rng = np.random.default_rng(2)
    a = rng.uniform(0, 2 * np.pi, 1500)
    r = rng.uniform(0.070, 0.075, 1500)
    z = rng.uniform(0.0, 0.065, 1500)
    centre = np.array([0.05, 0.12])
    pts = np.column_stack([centre[0] + r * np.cos(a), centre[1] + r * np.sin(a), z])
    est = estimate_dish(pts)
    np.testing.assert_allclose(est.centre[:2], centre, atol=2e-3)
    assert abs(est.rim_radius - 0.0725) < 3e-3
    g = grasp_candidates("bowl", pts)[0]
    away = centre - np.array([-0.615, 0.0])
    radial = (g.tcp[:2, 3] - centre) / np.linalg.norm(g.tcp[:2, 3] - centre)
    assert radial @ (away / np.linalg.norm(away)) > 0.999  # far side from the robot
    assert abs(abs(g.tcp[:2, 1] @ radial) - 1) < 1e-4  # fingers close radially
    assert abs(g.tcp[2, 3] - (est.top - GraspConfig().rim_depth)) < 1e-3


def _revolved_dish(radius, lip, flare_drop, n=3000, seed=0):
    """Points of a dish's lip wall (5 mm thick, ``lip`` tall, rim top at 0.03 + flare_drop) over a flare
    that narrows 2 cm per 1 cm down (``flare_drop`` tall)."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(0, 2 * np.pi, n)
    top = flare_drop + lip
    z = rng.uniform(0.0, top, n)
    r = np.where(z >= flare_drop, radius + rng.choice([-0.0025, 0.0025], n), radius - 2 * (flare_drop - z))
    return np.column_stack([r * np.cos(a), r * np.sin(a), z])


def test_a_tilted_dish_is_pinched_below_its_lip_where_the_fingers_close():
    """A plate resting tilted 4 deg (on a bowl's rim) with its far side down: the lip there is ~15 mm
    below the rim's highest point. The far-side pinch is measured from the lip there (`rim_top_at`), so
    the fingers hold the lip's full depth instead of its top few millimetres."""
    from spot_maniskill.execution.grasps import rim_top_at

    cfg = GraspConfig()
    radius, tilt = 0.1075, np.deg2rad(4.0)
    plate = _revolved_dish(radius, 0.02, 0.01, n=8000) @ se3.rot_y(tilt).T + [0.0, 0.0, 0.1]
    g = grasp_candidates("plate", plate)[0]
    est = estimate_dish(plate)
    assert g.info["rim_angle"] == pytest.approx(0.0, abs=0.01)  # the far side (+x) is the low side
    far_top = 0.1 + 0.03 * np.cos(tilt) - radius * np.sin(tilt)
    assert est.top - far_top > 0.013
    assert rim_top_at(plate, est, g.info["rim_angle"]) == pytest.approx(far_top, abs=1.5e-3)
    assert far_top - g.tcp[2, 3] == pytest.approx(cfg.rim_depth, abs=1.5e-3)
    level = _revolved_dish(radius, 0.02, 0.01, n=8000)
    lev = estimate_dish(level)
    assert rim_top_at(level, lev, 0.0) == pytest.approx(lev.top, abs=1e-3)
    assert rim_top_at(level[level[:, 0] < 0], lev, 0.0) == lev.top  # nothing seen there: the whole rim's


def test_rim_grasps_go_round_to_the_near_side_for_a_dish_at_the_edge_of_reach():
    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    centre = np.array([0.14, 0.22])  # the far rim is ~0.86 m from the Panda's base: out of reach
    pts = np.column_stack([centre[0] + 0.075 * np.cos(a), centre[1] + 0.075 * np.sin(a), np.full(400, 0.06)])
    pts = np.concatenate([pts, pts * [1, 1, 0]])
    cands = grasp_candidates("bowl", pts)
    offsets = {
        round(float(np.rad2deg(g.info["rim_angle"] - cands[0].info["rim_angle"]))) % 360 for g in cands
    }
    assert {0, 90, 180, 270} <= offsets  # all round the lip, the far side first
    near = min(cands, key=lambda g: np.linalg.norm(g.tcp[:2, 3] - [-0.615, 0.0]))
    assert np.linalg.norm(near.tcp[:2, 3] - [-0.615, 0.0]) < np.linalg.norm(centre - [-0.615, 0.0]) - 0.07


def test_leaned_rim_grasps_come_last_pinch_radially_and_bring_the_wrist_closer():
    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    centre = np.array([0.083, 0.242])  # a cup on top of a plate on a bowl, at the edge of reach
    rim = np.column_stack([centre[0] + 0.038 * np.cos(a), centre[1] + 0.038 * np.sin(a)])
    pts = np.concatenate([np.column_stack([rim, np.full(400, z)]) for z in (0.135, 0.145, 0.157)])
    cands = grasp_candidates("cup", pts)
    tilts = [g.info["tilt_deg"] for g in cands]
    n_upright = tilts.count(0.0)
    assert n_upright == 24 and set(tilts[n_upright:]) == set(GraspConfig().rim_tilt_deg)
    base = np.array([-0.615, 0.0])
    away = (centre - base) / np.linalg.norm(centre - base)
    for g in cands[n_upright:]:
        radial = (g.tcp[:2, 3] - centre) / np.linalg.norm(g.tcp[:2, 3] - centre)
        assert abs(g.tcp[2, 1]) < 1e-9 and abs(abs(g.tcp[:2, 1] @ radial) - 1) < 1e-6  # still radial
        approach = g.tcp[:3, 2]
        assert np.degrees(np.arccos(-approach[2])) == pytest.approx(g.info["tilt_deg"], abs=1e-6)
        assert approach[:2] @ away > 0  # fingertips lean away from the robot: the wrist comes closer
        wrist, upright_wrist = g.tcp[:3, 3] - 0.2 * approach, g.tcp[:3, 3] + [0, 0, 0.2]
        closer = 0.2 * np.sin(np.deg2rad(g.info["tilt_deg"])) * 0.5  # tangent within 60 deg of `away`
        assert np.linalg.norm(wrist[:2] - base) < np.linalg.norm(upright_wrist[:2] - base) - 0.9 * closer
        held = g.tcp @ g.object_in_tcp()  # the held cup's assumed frame stays upright
        np.testing.assert_allclose(held[:3, 2], [0, 0, -1], atol=1e-9)
        np.testing.assert_allclose(held[:3, 3], g.object_centre, atol=1e-9)


def test_grasps_near_a_failed_one_are_tried_last():
    from spot_maniskill.execution.grasps import order_after_failures

    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    pts = np.column_stack([0.075 * np.cos(a), 0.075 * np.sin(a), np.full(400, 0.06)])
    cands = grasp_candidates("bowl", np.concatenate([pts, pts * [1, 1, 0]]))
    assert order_after_failures(cands, [], 0.015) == cands
    failed = cands[0].tcp[:3, 3]
    reordered = order_after_failures(cands, [failed], 0.015)
    assert sorted(map(id, reordered)) == sorted(map(id, cands))  # a permutation
    assert np.linalg.norm(reordered[0].tcp[:3, 3] - failed) > 0.03  # the next pinch is round the lip
    assert reordered[0] is cands[2]  # the best remaining candidate keeps its rank
    last_two = reordered[-2:]  # the failed pinch and its 180-degree twin: same fingertip spot
    assert all(np.linalg.norm(g.tcp[:3, 3] - failed) < 1e-9 for g in last_two)


def test_pinches_whose_outer_finger_comes_down_on_a_neighbour_are_tried_last(packing):
    """A cup standing 1.8 cm from a bowl's lip on the far side from the robot: the far-side pinch's
    outer finger, pre-shaped to 0.9 x the rim radius, would come down inside the cup (what the voxelised
    obstacle points let through) and drag its wall along as it closes, so a pinch round the lip whose
    fingers clear the cup comes first."""
    import dataclasses

    from spot_maniskill.execution.executor import ExecutorConfig
    from spot_maniskill.execution.grasps import fingers_blocked

    def dish(centre, radius, height, n=600):
        a = np.linspace(0, 2 * np.pi, n, endpoint=False)
        ring = np.column_stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)])
        return np.concatenate([np.column_stack([ring, np.full(n, z)]) for z in np.linspace(0, height, 8)])

    bowl_centre = np.array([-0.114, -0.2])
    away = (bowl_centre - [-0.615, 0.0]) / np.linalg.norm(bowl_centre - [-0.615, 0.0])
    cup_centre = bowl_centre + (0.075 + 0.018 + 0.038) * away
    bowl, cup = dish(bowl_centre, 0.075, 0.065), dish(cup_centre, 0.038, 0.085)
    cands = grasp_candidates("bowl", bowl)
    ex = StepExecutor(packing, ExecutorConfig(rim_opening=0.9, finger_clearance=0.005))
    opening = ex.pregrasp_opening(cands[0])
    assert opening == pytest.approx(0.9 * cands[0].info["rim_radius"])
    assert fingers_blocked(cands[0], opening, cup, 0.06, 0.005)  # the far-side pinch lands in the cup
    assert not fingers_blocked(cands[0], opening, cup[:0], 0.06, 0.005)
    # coming down, the finger is inside the cup's hollow; its close sweeps the cup's near wall
    assert not fingers_blocked(dataclasses.replace(cands[0], width=opening), opening, cup, 0.0, 0.005)
    far = bowl_centre - 0.3 * away  # the same cup far away blocks nothing
    assert not any(fingers_blocked(g, opening, cup - [*(cup_centre - far), 0], 0.06, 0.005) for g in cands)
    clear = [g for g in cands if not fingers_blocked(g, opening, cup, 0.06, 0.005)]
    assert 0 < len(clear) < len(cands)
    for g in clear:  # what clears it is round the lip, away from the cup
        assert np.linalg.norm(g.tcp[:2, 3] - cup_centre) > 0.038 + 0.5 * opening
    # the executor's ordering: the clear pinches first, each group in the family's order
    ordered = ex.clear_fingers_first(cands, cup)
    assert ordered[: len(clear)] == clear
    assert ordered[len(clear) :] == [g for g in cands if not any(g is c for c in clear)]
    off = StepExecutor(packing, dataclasses.replace(ex.config, finger_clearance=None))
    assert off.clear_fingers_first(cands, cup) == cands
    open_fingers = StepExecutor(packing, dataclasses.replace(ex.config, rim_opening=None))
    assert open_fingers.pregrasp_opening(cands[0]) == pytest.approx(0.08)  # no pre-shape: fully open


# --- Chamfer distance -----------------------------------------------------------------------------------
def _reference_chamfer(a, b, dtype, squared, reduction):
    """Brute force: every pairwise difference in float64, of the points taken in ``dtype``."""
    a, b = np.asarray(a, dtype=dtype).astype(np.float64), np.asarray(b, dtype=dtype).astype(np.float64)
    d = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1))
    if squared:
        d = d * d
    one, other = d.min(1).mean(), d.min(0).mean()
    return {"sum": one + other, "mean": 0.5 * (one + other), "min": min(one, other)}[reduction]


def _chamfer_pairs():
    rng = np.random.default_rng(0)
    for m, n in ((1, 1), (5, 20), (7, 40), (300, 30), (250, 400), (3000, 1500)):  # 3000: two chunks
        a = (rng.normal(size=(m, 3)) * 0.05 + [0.1, -0.2, 0.05]).astype(np.float32)
        b = (rng.normal(size=(n, 3)) * 0.05 + [0.12, -0.2, 0.06]).astype(np.float32)
        yield a, b
        yield a, b.astype(np.float64) + 1e-3  # a float64 prediction (T applied to float32 points)
        part = a[rng.random(m) < 0.6]  # an overlapping partial view
        if len(part):
            yield a, part


def test_chamfer_distance_is_exact_and_symmetric_in_each_convention():
    """The closed loop's deviation (unsquared, "min", float32), a step's chamfer (unsquared, "mean") and the
    MDE label's (squared, "sum", float64) against brute force."""
    from spot_maniskill.geometry import chamfer_distance

    for a, b in _chamfer_pairs():
        for dtype, squared in ((np.float32, False), (np.float64, True), (np.float64, False)):
            for reduction in ("sum", "mean", "min"):
                got = chamfer_distance(a, b, squared=squared, reduction=reduction, dtype=dtype)
                want = _reference_chamfer(a, b, dtype, squared, reduction)
                rtol = 1e-5 if dtype == np.float32 else 1e-12
                np.testing.assert_allclose(got, want, rtol=rtol, atol=1e-15)
                assert got == chamfer_distance(b, a, squared=squared, reduction=reduction, dtype=dtype)
    for a, b in ((np.zeros((0, 3)), np.ones((4, 3))), (np.ones((4, 3)), np.zeros((0, 3)))):
        with pytest.raises(ValueError, match="empty"):
            chamfer_distance(a, b)
    with pytest.raises(ValueError, match="reduction"):
        chamfer_distance(np.ones((2, 3)), np.ones((2, 3)), reduction="max")


def test_chamfer_call_sites_keep_their_empty_set_conventions():
    from spot_maniskill.cloud import SegmentedCloud
    from spot_maniskill.learning.mde import deviation_label

    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(40, 3)).astype(np.float32), rng.normal(size=(30, 3)).astype(np.float32)
    classes = {0: "red_block", 1: "green_block"}
    pred = SegmentedCloud(np.concatenate([a, b]), np.repeat([0, 1], [40, 30]), classes)
    gone = pred.select(pred.object_ids == 0)  # object 1 vanished from view
    dev = object_deviations(gone, pred)
    assert dev[0] == pytest.approx(_reference_chamfer(a, a, np.float32, False, "min"), abs=1e-12)
    assert dev[1] == float("inf")
    start = pred.transform_object(1, se3.make_transform(translation=[0.05, 0.0, 0.0]))
    eps = 1e-4
    expected = (_reference_chamfer(a, a, np.float64, True, "sum") + eps) / (
        _reference_chamfer(a, a, np.float64, True, "sum") + eps
    )
    expected += (0.0 + eps) / (_reference_chamfer(b, start.object_points(1), np.float64, True, "sum") + eps)
    assert deviation_label(pred, gone, start, eps) == pytest.approx(expected, rel=1e-12)


def test_execution_does_not_import_the_learning_code():
    import ast
    from pathlib import Path

    import spot_maniskill.execution as execution

    for path in Path(execution.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            else:
                continue
            assert not any(n.startswith("spot_maniskill.learning") for n in names), path.name


@pytest.mark.sim
def test_task_executor_overrides_and_release_margin(packing):
    from types import SimpleNamespace

    from spot_maniskill.execution.executor import OPEN, ExecutorConfig, executor_config_for

    stacking = SimpleNamespace(unwrapped=SimpleNamespace(env_id="SpotBlockStacking-v1"))
    assert executor_config_for(stacking) == ExecutorConfig()  # its task definition sets no executor fields
    cfg = executor_config_for(packing)
    assert cfg.unchecked_descents and cfg.release_margin == pytest.approx(0.012)
    ex = StepExecutor(packing)
    assert ex.config == cfg
    # 5 cm block + 12 mm: each finger at 31 mm of its 40 mm travel, not fully open
    assert ex.release_command(0.05) == pytest.approx(2 * (0.031 + 0.01) / 0.05 - 1)
    assert ex.release_command(0.05) < OPEN and ex.release_command(None) == OPEN


@pytest.mark.sim
def test_rim_pinches_preshape_the_fingers_and_close_on_a_ramp(packing):
    """With ``rim_opening`` (table bussing's default) a rim pinch opens only in proportion to the dish's
    rim radius at the pre-grasp, and its close ramps down from there; blocks keep the one-step close."""
    import dataclasses

    from spot_maniskill.execution.executor import CLOSED, ExecutorConfig, width_command
    from spot_maniskill.execution.grasps import Grasp

    assert executor_config_for_bussing().rim_opening == pytest.approx(0.9)
    cfg = ExecutorConfig(rim_opening=0.9, soft_close_steps=8)
    ex = StepExecutor(packing, cfg)
    commands = [a[-1] for a in ex.set_gripper(CLOSED, ramp_from=0.03)]
    assert len(commands) == 8 + cfg.gripper_steps
    ramp = np.array(commands[:8])
    assert np.all(np.diff(ramp) < 0) and ramp[0] < width_command(0.03) and ramp[-1] == pytest.approx(CLOSED)
    assert all(c == CLOSED for c in commands[8:])
    tcp = np.eye(4)
    tcp[:3, 3] = [0.1, 0.0, 0.05]
    pts = np.zeros((20, 3))

    def segments(executor, kind, radius):
        g = Grasp(tcp, kind, 0.004, np.zeros(3), np.full(3, 0.05), 0.06, 0.0, {"rim_radius": radius})
        return {s.name: s for s in executor._segments(g, np.eye(4), pts, pts, np.zeros((0, 3)))}

    for radius, opening in ((0.034, 0.9 * 0.034), (0.107, 0.08)):  # a cup; a plate: capped at fully open
        segs = segments(ex, "rim", radius)
        assert segs["pregrasp"].gripper_after == pytest.approx(width_command(opening))
        assert segs["approach"].ramp_from == pytest.approx(opening)
    for executor, kind in (
        (ex, "top_down"),
        (StepExecutor(packing, dataclasses.replace(cfg, rim_opening=None)), "rim"),
    ):
        segs = segments(executor, kind, 0.034)
        assert segs["pregrasp"].gripper_after is None and segs["approach"].ramp_from is None


@pytest.mark.sim
def test_releases_ramp_the_fingers_open_from_the_closed_opening_with_soft_release_steps(packing):
    """With ``soft_release_steps`` (table bussing's default) the place's release opens the fingers on a
    ramp starting where the close held them (0 for a pinch, the squeezed width for a body grasp);
    without it the release is one step, as for blocks."""
    import dataclasses

    from spot_maniskill.execution.executor import OPEN, ExecutorConfig, width_command
    from spot_maniskill.execution.grasps import Grasp

    assert executor_config_for_bussing().soft_release_steps == 16
    cfg = ExecutorConfig(soft_release_steps=16)
    ex = StepExecutor(packing, cfg)
    commands = [a[-1] for a in ex.set_gripper(OPEN, ramp_from=0.0, ramp_steps=16)]
    assert len(commands) == 16 + cfg.gripper_steps
    ramp = np.array(commands[:16])
    assert np.all(np.diff(ramp) > 0) and ramp[0] > width_command(0.0) and ramp[-1] == pytest.approx(OPEN)
    tcp = np.eye(4)
    tcp[:3, 3] = [0.1, 0.0, 0.05]
    pts = np.zeros((20, 3))

    def place(executor, kind, width):
        g = Grasp(tcp, kind, width, np.zeros(3), np.full(3, 0.05), 0.06, 0.0, {})
        segs = {s.name: s for s in executor._segments(g, np.eye(4), pts, pts, np.zeros((0, 3)))}
        return segs["place"]

    assert place(ex, "rim", 0.004).ramp_from == 0.0 and place(ex, "rim", 0.004).ramp_steps == 16
    body = place(ex, "body", 0.07)
    assert body.ramp_from == pytest.approx(0.07 - cfg.righting.squeeze) and body.ramp_steps == 16
    one_step = place(
        StepExecutor(packing, dataclasses.replace(cfg, soft_release_steps=None)), "top_down", 0.05
    )
    assert one_step.ramp_from is None


def executor_config_for_bussing():
    from types import SimpleNamespace

    from spot_maniskill.execution.executor import executor_config_for

    return executor_config_for(SimpleNamespace(unwrapped=SimpleNamespace(env_id="SpotTableBussing-v1")))


@pytest.mark.sim
def test_shelf_placement_lifts_over_the_wall_and_lands_on_target(packing):
    """A block carried from beside the shelf onto the board next to its side wall: the lift clears the wall
    (a straight lift of min_lift left the held block to scrape it, slip ~8 mm along the fingers and land
    1.4 cm up on the wall: this scene's first step, measured) and the block lands within 5 mm of its
    target."""
    from spot_maniskill.pipeline import build_planner
    from spot_maniskill.scene import Scene
    from spot_maniskill.tasks.constrained_packing.suites import SUITE_DIR

    scene = Scene.load(SUITE_DIR / "003.json")
    packing.reset(seed=1, options={"scene": scene})
    cloud = render_cloud(packing)
    plan = build_planner(scene.env_id, scene.goal, "spot", "oracle", "uniform", "none").plan(
        cloud, np.random.default_rng(1)
    )
    step = plan.steps[0]
    goal = step.transform @ _pose(packing, step.object_id)
    result = execute_step(packing, cloud, step.object_id, step.transform, executor=StepExecutor(packing))
    assert result.ok, result.to_dict()
    final = _pose(packing, step.object_id)
    assert np.linalg.norm(final[:2, 3] - goal[:2, 3]) < 0.005
    assert abs(final[2, 3] - goal[2, 3]) < 0.003  # resting on the board, not on the wall


# --- execution ------------------------------------------------------------------------------------------
@pytest.mark.sim
def test_one_step_plan_executes_with_rotation(env, executor):
    env.reset(seed=0)
    cloud = render_cloud(env)
    T = stack_transform(cloud, extra_yaw=EXTRA_YAW)
    goal = T @ _pose(env, RED)
    assert executor.reachable(cloud, RED, T)  # the planner's check agrees with the step that follows
    result = execute_plan(
        env, plan_from_actions(cloud, [(RED, T)]), closed_loop=False, cloud=cloud, executor=executor
    )
    assert result.reason == "done" and result.steps[0].ok, result.to_dict()
    assert result.success and result.evaluation["blocks_placed"] == 3
    final = _pose(env, RED)
    assert np.linalg.norm(final[:3, 3] - goal[:3, 3]) < 0.01
    assert abs(np.rad2deg(_yaw_mod90(se3.yaw_of(final) - se3.yaw_of(goal)))) < 5.0
    # the rotation really was applied: red sits 30 deg (mod 90) off green
    assert abs(np.rad2deg(_yaw_mod90(se3.yaw_of(final) - se3.yaw_of(_pose(env, GREEN)))) - 30.0) < 5.0
    step = result.steps[0]
    assert 100 < step.env_steps < 600 and step.placement_error < 0.01
    d = result.to_dict()
    assert d["steps"][0]["ok"] and isinstance(d["steps"][0]["grasp"]["tcp"], list)


@pytest.mark.sim
def test_unreachable_step_is_reported_not_raised(env, executor):
    env.reset(seed=1)
    cloud = render_cloud(env)
    T = se3.make_transform(translation=[2.0, 0.0, 0.0])
    assert not executor.reachable(cloud, RED, T)
    r = execute_step(env, cloud, RED, T, executor=executor)
    assert not r.ok and r.reason == "unreachable" and r.env_steps == 0
    passes = executor.config.dry_run_passes
    assert r.candidates_tried == 4 * passes and len(r.grasp["failed_segments"]) == 4 * passes
    r = execute_step(env, cloud.select(cloud.object_ids != RED), RED, T, executor=executor)
    assert not r.ok and r.reason == "no_points"


def test_a_path_that_dips_below_both_ends_is_refused(env, executor):
    """The motion planner does not see the table: a planned path whose TCP goes further below both its start
    and its target than `ExecutorConfig.max_dip` is refused; one that stays level is not."""
    env.reset(seed=0)
    q = executor.qpos()
    low = q.copy()
    low[1] += 0.4  # the shoulder leans forward: the hand goes down and out
    assert executor.motion.tcp_pose(low)[2, 3] < executor.motion.tcp_pose(q)[2, 3] - 0.05
    there_and_back = {"position": np.stack([q[:7], low[:7], q[:7]])}
    target = executor.motion.tcp_pose(q)
    assert executor.dips(there_and_back, q, target)
    assert not executor.dips({"position": np.stack([q[:7], q[:7]])}, q, target)
    assert not executor.dips(there_and_back, q, executor.motion.tcp_pose(low))  # ends low: no dip
    unchecked = StepExecutor(env, dataclasses.replace(executor.config, max_dip=None))
    assert not unchecked.dips(there_and_back, q, target)


@pytest.mark.sim
def test_closed_loop_replans_after_a_nudge(env, executor):
    env.reset(seed=2)
    cloud = render_cloud(env)
    plan = plan_from_actions(cloud, [(RED, free_spot_transform(cloud)), (RED, np.eye(4))])
    calls = []

    def planner_fn(c):  # deterministic stand-in for SPOT: red onto green, from the new cloud
        calls.append(c)
        return plan_from_actions(c, [(RED, stack_transform(c))])

    def nudge(e, step_result):  # test-only disturbance: shove red 4 cm after the first step
        if step_result.step_index == 0:
            red = e.unwrapped.objects[RED]
            p = red.pose.sp
            red.set_pose(sapien.Pose(p.p + np.array([0.0, 0.04, 0.0]), p.q))

    result = execute_plan(
        env, plan, planner_fn=planner_fn, closed_loop=True, executor=executor, after_step=nudge
    )
    assert result.n_replans == 1 and len(calls) == 1, result.to_dict()
    assert result.replans[0]["after_step"] == 0 and result.replans[0]["why"].startswith("deviation")
    assert result.steps[0].deviation[RED] > 0.012 and result.steps[0].deviation[GREEN] < 0.005
    assert [s.ok for s in result.steps] == [True, True] and result.plan_lengths == [2, 1]
    assert result.success


@pytest.mark.sim
def test_deviation_is_small_for_an_unchanged_scene(env):
    env.reset(seed=3)
    a, b = render_cloud(env), render_cloud(env)
    dev = object_deviations(b, a)
    assert set(dev) == {RED, GREEN, BLUE} and max(dev.values()) < 1e-3
    moved = a.transform_object(RED, se3.make_transform(translation=[0.03, 0, 0]))
    assert object_deviations(b, moved)[RED] > 0.01


@pytest.mark.sim
def test_policy_runs_spot_in_a_plain_loop(env):
    obs, _ = env.reset(seed=4)
    cloud = render_cloud(env)
    plan = plan_from_actions(cloud, [(RED, stack_transform(cloud))])
    policy = SpotPolicy(env, plan=plan, closed_loop=False)
    policy.reset(obs)
    successes = []
    with cheap_steps(env):
        for _ in range(1000):
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            successes.append(bool(info["success"][0]))
            if policy.done:
                break
    assert policy.done and policy.result.success, policy.result.to_dict()
    assert successes[-1] and any(successes)  # ManiSkill's success_at_end / success_once
    assert policy.result.env_steps == policy.n_actions
    assert policy.result.env_steps == len(successes) - 1  # the last call held still


@pytest.mark.sim
def test_policy_from_env_runs_spot_under_cpu_gym_wrapper_and_replans_on_reset():
    """SPOT with the shipped models in a ten-line loop on unbatched numpy observations; the env
    terminates on success before the arm retreats, and the result says so; a new episode gets a new plan
    without `reset`."""
    from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper

    env = CPUGymWrapper(
        make_env("SpotBlockStacking", control_mode="pd_joint_pos", sampler="plan_length", plan_length=1)
    )
    policy = SpotPolicy.from_env(env)
    obs, _ = env.reset(seed=4)
    assert isinstance(obs["pointcloud"]["xyzw"], np.ndarray) and obs["pointcloud"]["xyzw"].ndim == 2
    with cheap_steps(env):
        for _ in range(1500):
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            if terminated or truncated or policy.done:
                break
    assert policy.plan.found and len(policy.plan.steps) == 1
    assert terminated and info["success"] and policy.result.success, policy.result.to_dict()
    assert policy.result.reason in ("done", "stopped_early") and policy.result.env_steps == policy.n_actions
    first = policy.plan
    obs, _ = env.reset(seed=5)
    policy(obs)
    assert policy.plan is not first and policy.plan.found and policy.n_actions == 1
    env.close()


@pytest.mark.sim
def test_policy_never_reads_the_object_poses_of_state_observations(env):
    """Observations that also carry state (object poses, the goal) give the plan of the cloud alone:
    poisoned poses change nothing."""
    import torch

    obs, _ = env.reset(seed=4)
    poisoned = {**obs, "extra": {**obs["extra"], "object_pose": torch.full((1, 21), float("nan"))}}
    plans = []
    for o in (obs, poisoned):
        policy = SpotPolicy.from_env(env)
        policy(o)
        plans.append(policy.plan)
    assert plans[0].found
    assert [(s.object_id, s.transform.tolist()) for s in plans[0].steps] == [
        (s.object_id, s.transform.tolist()) for s in plans[1].steps
    ]


@pytest.mark.sim
def test_rim_pick_and_place_of_a_bowl_on_the_bussing_table():
    import dataclasses

    from spot_maniskill.execution.executor import executor_config_for
    from spot_maniskill.execution.grasps import estimate_dish

    env = make_env("SpotTableBussing", control_mode="pd_joint_pos")
    try:
        base = env.unwrapped
        with cheap_steps(env):  # find a scene with a free-standing bowl without rendering
            for seed in range(60):
                env.reset(seed=seed)
                towers = base.episode_scene().meta["towers"]
                free = [t[0] for t in towers if len(t) == 1 and base.object_class_names[t[0]] == "bowl"]
                if free:
                    break
            else:
                pytest.skip("no free-standing bowl in the first 60 scenes")
        oid = free[0]
        cloud = render_cloud(env)
        est = estimate_dish(cloud.object_points(oid))
        others = [estimate_dish(cloud.object_points(o)) for o in cloud.movable_ids if o != oid]
        target = None
        for d, a in itertools.product((0.15, 0.2, 0.25), np.linspace(0, 2 * np.pi, 24, endpoint=False)):
            p = est.centre[:2] + d * np.array([np.cos(a), np.sin(a)])
            reachable = np.linalg.norm(p - [-0.615, 0.0]) < 0.62 and p[0] > -0.25 and abs(p[1]) < 0.3
            if reachable and all(
                np.linalg.norm(p - o.centre[:2]) > o.rim_radius + est.rim_radius + 0.03 for o in others
            ):
                target = p
                break
        assert target is not None
        T = se3.yaw_about(est.centre, np.deg2rad(20.0), [*(target - est.centre[:2]), 0.0])
        goal = T @ _pose(env, oid)
        config = dataclasses.replace(executor_config_for(env), joint_vel_limits=0.5, joint_acc_limits=0.5)
        assert config.rim_opening is not None  # the task's pre-shaped, ramped rim pinch
        executor = StepExecutor(env, config)
        r = execute_step(env, cloud, oid, T, executor=executor)
        assert r.ok, r.to_dict()
        assert r.grasp["kind"] == "rim" and r.gripper_width > 0.002
        final = _pose(env, oid)
        assert np.linalg.norm(final[:3, 3] - goal[:3, 3]) < 0.015
        assert np.rad2deg(np.arccos(np.clip(final[2, 2], -1, 1))) < 5.0  # upright
    finally:
        env.close()


def test_slowed_paths_keep_their_waypoints_and_bussing_lifts_and_carries_slowly():
    from types import SimpleNamespace

    from spot_maniskill.execution.executor import executor_config_for, slowed

    path = np.array([[0.0, 1.0], [0.4, 1.0], [1.0, 0.0]])
    out = slowed({"position": path, "status": "Success"}, 4)
    assert out["status"] == "Success" and out["position"].shape == (9, 2)
    np.testing.assert_allclose(out["position"][::4], path)  # every planned waypoint, in order
    np.testing.assert_allclose(out["position"][2], [0.2, 1.0])  # half-way between the first two
    assert slowed({"position": path}, 1)["position"] is path
    bussing = executor_config_for(SimpleNamespace(unwrapped=SimpleNamespace(env_id="SpotTableBussing-v1")))
    assert bussing.lift_slowdown > 1 and bussing.transit_slowdown > 1


@pytest.mark.sim
def test_measured_start_segments_are_planned_again_from_the_joints_the_arm_has(env):
    """`ExecutorConfig.measured_start`: the lift and the retreat are planned from the measured joints when
    they run (besides the dry run), even where the arm stands within `reuse_tolerance` of the planned start;
    the other segments are followed as dry-run planned. Table bussing turns it on."""
    from types import SimpleNamespace

    from spot_maniskill.execution.executor import ExecutorConfig, executor_config_for

    env.reset(seed=0)
    ex = StepExecutor(env, ExecutorConfig(measured_start=("lift", "retreat")))
    calls = []
    plan_segment = ex._plan_segment

    def recording(seg, qpos, obstacles):
        calls.append((seg.name, np.array(qpos[:7], dtype=float), ex.qpos()[:7].copy()))
        return plan_segment(seg, qpos, obstacles)

    ex._plan_segment = recording
    cloud = render_cloud(env)
    T = stack_transform(cloud)
    result = execute_plan(
        env, plan_from_actions(cloud, [(RED, T)]), closed_loop=False, cloud=cloud, executor=ex
    )
    assert result.success, result.to_dict()
    names = [c[0] for c in calls]
    assert names.count("lift") == 2 and names.count("retreat") == 2, names
    assert names.count("pregrasp") == names.count("transit") == names.count("place") == 1, names
    for name in ("lift", "retreat"):
        _, start, measured = [c for c in calls if c[0] == name][-1]
        np.testing.assert_allclose(start, measured)  # planned from where the arm was
    bussing = executor_config_for(SimpleNamespace(unwrapped=SimpleNamespace(env_id="SpotTableBussing-v1")))
    assert set(bussing.measured_start) == {"lift", "retreat"}


@pytest.mark.sim
def test_screw_motions_are_continued_until_they_end_on_their_target(env):
    """mplib's screw motion integrates the twist open loop: a 15 cm move with the wrist turned 80 deg and
    tilted 25 deg ends ~15 mm off its target; continued from where it ended, within the planner's
    ``goal_tolerance``."""
    env.reset(seed=0)
    motion = StepExecutor(env).motion
    q = np.asarray(env.unwrapped.agent.robot.get_qpos()[0].numpy(), dtype=np.float64)
    start = motion.tcp_pose(q)
    turn = se3.make_transform(se3.rot_y(np.deg2rad(25.0)) @ se3.rot_z(np.deg2rad(80.0)))
    target = se3.make_transform(translation=[0.05, 0.12, -0.15]) @ start @ turn
    errors = {}
    for refinements in (0, motion.max_refinements):
        motion.max_refinements = refinements
        res = motion.plan_pose(target, q, "screw", False, False)
        assert res is not None
        end = motion.tcp_pose(np.concatenate([res["position"][-1], q[7:]]))
        errors[refinements] = float(np.linalg.norm(end[:3, 3] - target[:3, 3]))
    assert errors[0] > 0.005 and min(errors.values()) <= motion.goal_tolerance, errors


@pytest.mark.sim
def test_the_retreat_backs_off_along_the_fingers_when_they_point_sideways(executor):
    """After the release the TCP goes straight up, or back along its approach axis when the hand is
    horizontal (a dish set upright by `righting`), so the open fingers do not lift the dish."""
    cfg = executor.config
    down = se3.make_transform(np.diag([1.0, -1.0, -1.0]), [0.1, 0.0, 0.05])
    up = executor._retreat(down)
    np.testing.assert_allclose(up[:3, 3], down[:3, 3] + [0, 0, cfg.release_height + cfg.pregrasp_height])
    side = se3.make_transform(
        np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]), [0.1, 0.0, 0.05]
    )
    assert side[0, 2] == 1.0  # the approach axis points along +x
    back = executor._retreat(side)
    np.testing.assert_allclose(back[:3, 3], side[:3, 3] + [-cfg.pregrasp_height, 0, cfg.release_height])


def test_success_is_judged_once_the_objects_are_at_rest():
    """`judge_at_rest`: the arm holds still while anything moves, at most ``settle_steps`` steps; a scene
    that succeeds or is static is judged at once."""
    from types import SimpleNamespace

    from spot_maniskill.execution.closed_loop import judge_at_rest

    def scene(moving_for: int, success_at_rest: bool):
        state = {"t": 0}

        def evaluate():
            rest = state["t"] >= moving_for
            return {"success": rest and success_at_rest, "is_static": rest}

        def step(action):
            assert action == "hold"
            state["t"] += 1

        return SimpleNamespace(unwrapped=SimpleNamespace(evaluate=evaluate), step=step)

    holder = SimpleNamespace(hold_action=lambda: "hold")
    flags, n = judge_at_rest(scene(5, True), holder, settle_steps=40)
    assert flags["success"] and n == 5
    flags, n = judge_at_rest(scene(5, False), holder, settle_steps=40)
    assert not flags["success"] and flags["is_static"] and n == 5  # fallen: judged when still
    flags, n = judge_at_rest(scene(100, True), holder, settle_steps=40)
    assert not flags["success"] and n == 40  # still moving when the wait runs out
    assert judge_at_rest(scene(0, True), holder)[1] == 0
