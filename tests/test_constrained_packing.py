"""SpotConstrainedPacking-v1: env creation, seeding, observation, segmentation, scenes, success, validation,
and the simulator-free geometry helpers (packer, blocked placements, suite files)."""

from __future__ import annotations

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import spot_maniskill.tasks  # noqa: F401  (registers the envs)
from spot_maniskill import se3
from spot_maniskill.cloud import SHELF_ID, TABLE_ID
from spot_maniskill.observation import observe
from spot_maniskill.scene import Scene, SceneError, SceneObject
from spot_maniskill.tasks.constrained_packing.config import ENV_ID, ConstrainedPackingConfig
from spot_maniskill.tasks.constrained_packing.layout import (
    disturbed_objects,
    footprint_aabb,
    placements_blocked,
)
from spot_maniskill.tasks.constrained_packing.packing import pack_rows, packed_board_spot
from spot_maniskill.tasks.constrained_packing.samplers import sample_packing_scene
from spot_maniskill.tasks.constrained_packing.shelf import ShelfConfig
from spot_maniskill.tasks.constrained_packing.suites import GOAL_SEEDS, SUITE_DIR, SUITE_SEEDS, generate_suite

SETTLE_STEPS = 5
POINT_TOLERANCE = 0.006
"""Points of a block lie within its box grown by this (m): 1 mm quantisation plus edge pixels."""


@pytest.fixture(scope="module")
def env():
    e = gym.make(ENV_ID, obs_mode="pointcloud", render_backend="cpu", sim_backend="cpu")
    yield e
    e.close()


def _hold(env, n: int = SETTLE_STEPS) -> dict:
    info = {}
    for _ in range(n):
        _, _, _, _, info = env.step(torch.zeros(env.action_space.shape))
    return info


def _goal_scene(k: int = 0) -> Scene:
    return Scene.load(SUITE_DIR / f"goal_{k:03d}.json")


def _replace(scene: Scene, obj_id: int, **changes) -> Scene:
    objs = tuple(dataclasses.replace(o, **changes) if o.id == obj_id else o for o in scene.objects)
    return Scene(scene.env_id, objs, scene.goal, scene.meta)


def _stacked_scene(env) -> Scene:
    """A goal scene with one block moved on top of another shelved block (first pair that validates)."""
    goal = _goal_scene(0)
    board_top = env.unwrapped.shelf_cfg.board_top
    for lower in goal.objects:
        for upper in goal.objects:
            if upper.id == lower.id:
                continue
            z = board_top + lower.size[2] + 0.5 * upper.size[2]
            scene = _replace(goal, upper.id, pose=(lower.pose[0], lower.pose[1], z, *lower.pose[3:]))
            try:
                env.unwrapped.validate_scene(scene)
            except SceneError:
                continue
            return scene
    raise AssertionError("no stackable pair in goal_000")


def _points_in_box(points: np.ndarray, obj: SceneObject, tol: float) -> np.ndarray:
    local = se3.apply(se3.invert(se3.pose_to_matrix(np.array(obj.pose))), points.astype(np.float64))
    return np.all(np.abs(local) <= 0.5 * np.array(obj.size) + tol, axis=1)


# --- env ---------------------------------------------------------------------------------------------
@pytest.mark.sim
def test_creates(env):
    base = env.unwrapped
    assert base.spec.id == ENV_ID
    assert base.reconfiguration_freq == 1
    assert len(base.objects) == 4
    assert base.object_class_names == {i: "block" for i in range(4)}


@pytest.mark.sim
def test_deterministic_reset_by_seed(env):
    base = env.unwrapped
    env.reset(seed=11)
    a = base.current_scene()
    env.reset(seed=12)
    b = base.current_scene()
    env.reset(seed=11)
    c = base.current_scene()
    assert a.to_dict()["objects"] == c.to_dict()["objects"]
    assert a.geometry_key() != b.geometry_key(), "seeded resets should draw new block sizes"
    for scene in (a, b):
        base.validate_scene(scene)
        assert all(abs(o.pose[2] - 0.5 * o.size[2]) < 1e-4 for o in scene.objects), (
            "blocks start on the table"
        )


@pytest.mark.sim
def test_blocks_rest_and_have_points_on_table(env):
    base = env.unwrapped
    env.reset(seed=3)
    before = base.object_poses()[0, :, :3].clone()
    _hold(env)
    drift = (base.object_poses()[0, :, :3] - before).norm(dim=-1)
    assert float(drift.max()) < 0.005
    cloud = observe(env)
    scene = base.current_scene()
    for o in scene.objects:
        pts = cloud.object_points(o.id)
        assert len(pts) > 50, f"block {o.id} has only {len(pts)} points"
        assert np.mean(_points_in_box(pts, o, POINT_TOLERANCE)) > 0.99, f"block {o.id}: points off its box"
    assert len(cloud.object_points(TABLE_ID)) > 0


@pytest.mark.sim
def test_shelf_points_and_segmentation(env):
    base = env.unwrapped
    env.reset(options={"scene": _goal_scene(1)})
    seg = base.segmentation_map()
    assert seg[int(base.shelf.per_scene_id[0])] == SHELF_ID
    assert {seg[int(a.per_scene_id[0])] for a in base.objects} == {0, 1, 2, 3}
    cloud = observe(env)
    shelf = cloud.object_points(SHELF_ID)
    assert len(shelf) > 50
    cfg = base.shelf_cfg
    assert shelf[:, 2].max() == pytest.approx(cfg.height, abs=0.005)
    for o in base.current_scene().objects:
        pts = cloud.object_points(o.id)
        assert len(pts) > 50, f"block {o.id} on the shelf has only {len(pts)} points"
        assert np.all(pts[:, 2] > cfg.board_top - 0.003), f"block {o.id}: points below the board"
        assert np.mean(_points_in_box(pts, o, POINT_TOLERANCE)) > 0.99, f"block {o.id}: points off its box"


@pytest.mark.sim
def test_scene_round_trip(env, tmp_path):
    base = env.unwrapped
    env.reset(seed=21)
    _hold(env)
    saved = base.current_scene().save(tmp_path / "scene.json")
    env.reset(seed=22)
    env.reset(options={"scene": str(saved)})
    loaded = Scene.load(saved)
    assert base.geometry_key() == loaded.geometry_key()
    poses = base.object_poses()[0].cpu().numpy()
    for o in loaded.objects:
        np.testing.assert_allclose(poses[o.id, :3], o.pose[:3], atol=1e-5)


@pytest.mark.sim
def test_success_goal_random_and_stacked(env):
    base = env.unwrapped
    for k in range(len(GOAL_SEEDS)):
        env.reset(options={"scene": _goal_scene(k)})
        info = _hold(env)
        assert bool(info["success"]) and int(info["n_on_shelf"]) == 4, f"goal_{k:03d}: {info}"
        assert not bool(info["any_stacked"])
    env.reset(options={"scene": SUITE_DIR / "000.json"})
    info = _hold(env)
    assert not bool(info["success"]) and int(info["n_on_shelf"]) == 0
    env.reset(options={"scene": _stacked_scene(env)})
    info = _hold(env)
    assert not bool(info["success"])
    assert bool(info["any_stacked"]) and int(info["n_on_shelf"]) == 3
    assert base.evaluate()["on_shelf"].shape == (1, 4)


@pytest.mark.sim
@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda s: _replace(s, 0, cls="mug"), "unknown class 'mug'"),
        (lambda s: Scene(s.env_id, s.objects[:3], s.goal, s.meta), "exactly 4 blocks"),
        (lambda s: _replace(s, 1, size=(0.085, 0.08, 0.05)), "exceeds the gripper"),
        (lambda s: _replace(s, 2, size=(0.06, 0.05, 0.02)), "outside [0.03, 0.09]"),
        (lambda s: _replace(s, 1, pose=s.objects[0].pose), "objects 0 (block) and 1 (block) overlap"),
        (lambda s: _replace(s, 3, pose=(-0.02, 0.0, 0.11, 1.0, 0.0, 0.0, 0.0)), "overlaps the shelf (board)"),
        (
            lambda s: _replace(s, 3, pose=(0.065, 0.0, 0.17, 1.0, 0.0, 0.0, 0.0)),
            "overlaps the shelf (back_wall)",
        ),
        (
            lambda s: Scene("SpotBlockStacking-v1", s.objects, s.goal, s.meta),
            "not 'SpotConstrainedPacking-v1'",
        ),
    ],
)
def test_bad_scenes_rejected(env, edit, message):
    scene = edit(Scene.load(SUITE_DIR / "001.json"))
    with pytest.raises(SceneError) as err:
        env.reset(options={"scene": scene})
    assert message in str(err.value)


@pytest.mark.sim
def test_no_reconfigure_keeps_sizes_and_config_kwargs():
    e = gym.make(
        ENV_ID,
        obs_mode="state",
        render_backend="none",
        sim_backend="cpu",
        reconfiguration_freq=0,
        task_config={"size_z_range": [0.05, 0.06]},
    )
    try:
        base = e.unwrapped
        e.reset(seed=1)
        a = base.current_scene()
        e.reset(seed=2)
        b = base.current_scene()
        assert a.geometry_key() == b.geometry_key()
        assert a.to_dict()["objects"] != b.to_dict()["objects"]
        assert all(0.05 <= o.size[2] <= 0.06 for o in a.objects)
    finally:
        e.close()


# --- geometry without a simulator --------------------------------------------------------------------
def test_sampled_sizes_pack_and_poses_valid():
    cfg, shelf = ConstrainedPackingConfig(), ShelfConfig()
    for seed in range(30):
        scene = sample_packing_scene(cfg, shelf, np.random.default_rng(seed))
        packing = scene.meta["packing"]
        assert packing is not None and packing["slack"] >= 0
        assert 0.35 < packing["ratio"] < 0.7
        for o in scene.objects:
            for axis, rng in enumerate((cfg.size_x_range, cfg.size_y_range, cfg.size_z_range)):
                assert rng[0] <= o.size[axis] <= rng[1]
            assert cfg.table_abs_y_range[0] <= abs(o.pose[1]) <= cfg.table_abs_y_range[1]


def test_packed_board_spot_packs_back_first_with_clearances():
    """Demonstration spots: inside the free board, grasp side along x, the first against the back wall's
    finger gap, later ones clear of the earlier by the layout's gaps; a full board gives None."""
    cfg, shelf = ConstrainedPackingConfig(), ShelfConfig()
    gaps = cfg.layout
    filled = 0
    for seed in range(20):
        rng = np.random.default_rng(seed)
        scene = sample_packing_scene(cfg, shelf, rng)
        placed: list[SceneObject] = []
        for o in scene.objects:
            pose = packed_board_spot(o, placed, shelf, gaps, rng)
            if pose is None:
                break
            new = SceneObject(o.id, o.cls, o.size, tuple(pose))
            lo, hi = footprint_aabb(new)
            assert np.all(lo >= shelf.board_min_xy - 1e-3) and np.all(hi <= shelf.board_max_xy - 1e-3)
            yaw = float(se3.yaw_of(se3.pose_to_matrix(pose))) % np.pi  # the shorter side along x
            want = 0.5 * np.pi if o.size[0] >= o.size[1] else 0.0
            assert min(abs(yaw - want), np.pi - abs(yaw - want)) < np.deg2rad(10.0)
            assert pose[2] == pytest.approx(shelf.board_top + o.size[2] / 2)
            if not placed:
                assert hi[0] == pytest.approx(shelf.board_max_xy[0] - gaps.finger_gap, abs=0.0045)
            for e in placed:
                elo, ehi = footprint_aabb(e)
                apart_x = lo[0] >= ehi[0] + gaps.finger_gap - 1e-6 or hi[0] <= elo[0] - gaps.finger_gap + 1e-6
                apart_y = lo[1] >= ehi[1] + gaps.side_gap - 1e-6 or hi[1] <= elo[1] - gaps.side_gap + 1e-6
                assert apart_x or apart_y
            placed.append(new)
        filled += len(placed) == len(scene.objects)
    assert filled >= 5  # the greedy order fills the board often, not always (pack_rows always does)
    crowded = [
        SceneObject(9, "block", (0.16, 0.18, 0.05), (shelf.board_centre_xy[0], 0.0, 0.145, 1, 0, 0, 0))
    ]
    assert packed_board_spot(scene.objects[0], crowded, shelf, gaps, np.random.default_rng(0)) is None


def test_pack_rows_lines_rows_up_back_to_front():
    """Each row's blocks share a back line a finger gap in front of the deepest block of the row behind
    (the first: of the back wall), against the +y and the -y side wall."""
    cfg, shelf = ConstrainedPackingConfig(), ShelfConfig()
    gaps = cfg.layout
    for seed in range(10):
        goal = sample_packing_scene(cfg, shelf, np.random.default_rng(seed), "goal")
        back = shelf.board_max_xy[0] - gaps.finger_gap
        for row in goal.meta["packing"]["rows"]:
            boxes = [footprint_aabb(goal.objects[i]) for i in row]
            assert all(hi[0] == pytest.approx(back, abs=1e-9) for _, hi in boxes)
            assert boxes[0][1][1] == pytest.approx(shelf.board_max_xy[1] - gaps.side_gap, abs=1e-9)
            if len(row) > 1:
                assert boxes[1][0][1] == pytest.approx(shelf.board_min_xy[1] + gaps.side_gap, abs=1e-9)
            back = min(lo[0] for lo, _ in boxes) - gaps.finger_gap


def test_pack_rows_rejects_oversized():
    big = [(0.08, 0.06, 0.05)] * 4
    assert pack_rows(big, ShelfConfig(board_depth=0.14)) is None
    assert pack_rows(big, ShelfConfig(board_depth=0.2, board_width=0.2)) is not None


def test_placements_blocked_front_and_top():
    goal = _goal_scene(0)
    shelf = ShelfConfig()
    rows = goal.meta["packing"]["rows"]
    back_to_front = [goal.objects[i] for row in rows for i in row]
    front_to_back = [goal.objects[i] for row in reversed(rows) for i in row]
    assert not any(placements_blocked(back_to_front, shelf, "front"))
    blocked = placements_blocked(front_to_back, shelf, "front")
    assert blocked[:2] == [False, False] and all(blocked[2:])
    assert not any(placements_blocked(front_to_back, shelf, "top"))
    on_top = dataclasses.replace(goal.objects[rows[1][0]], id=9)
    assert placements_blocked(back_to_front + [on_top], shelf, "top")[-1]


def test_disturbed_objects():
    goal = _goal_scene(0)
    moved = _replace(goal, 2, pose=(0.0, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0))
    assert disturbed_objects(goal, moved, moved=2) == []
    pushed = _replace(moved, 0, pose=(goal.objects[0].pose[0] + 0.02, *goal.objects[0].pose[1:]))
    assert disturbed_objects(goal, pushed, moved=2) == [0]


def test_suite_files_reproducible(tmp_path):
    paths = generate_suite(tmp_path)
    assert len(paths) == len(SUITE_SEEDS) + len(GOAL_SEEDS)
    for p in paths:
        shipped = SUITE_DIR / p.name
        assert json.loads(shipped.read_text()) == json.loads(p.read_text()), (
            f"{p.name} differs from the generator"
        )
