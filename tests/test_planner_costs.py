"""Collision cost, heuristics and goals on synthetic clouds."""

from __future__ import annotations

import numpy as np
import pytest
from planner_synthetic import BLOCK, block_scene, box_points, make_cloud, packing_scene, tableware

from spot_maniskill import se3
from spot_maniskill.cloud import CloudError
from spot_maniskill.planners.collision import CollisionConfig, VoxelCollision
from spot_maniskill.surfaces import HiddenSurfaceError, SurfaceMemory, estimate_support_surface
from spot_maniskill.task import get_task
from spot_maniskill.tasks.block_stacking.goal import BlockStackingGoal
from spot_maniskill.tasks.constrained_packing.goal import ConstrainedPackingGoal
from spot_maniskill.tasks.table_bussing.goal import TableBussingGoal


# --- collision ------------------------------------------------------------------------------------
def brute_force_ratio(action: np.ndarray, anchor: np.ndarray, cfg: CollisionConfig) -> float:
    """SPOT's original collision check literally: replicate the action upwards, voxelise both, count shared-voxel points."""
    v, lo, G = cfg.voxel, cfg.lower, np.array(cfg.shape)
    n = max(int(np.ceil((cfg.z_upper - action[:, 2].max()) / v)) + 1, 1)
    swept = np.concatenate([action + np.array([0, 0, j * v]) for j in range(n)])

    def vox(p):
        idx = np.floor((p - lo) / v + 1e-9).astype(int)
        return idx[np.all((idx >= 0) & (idx < G), axis=1)]

    occ = np.zeros(cfg.shape, dtype=bool)
    a = vox(anchor)
    occ[a[:, 0], a[:, 1], a[:, 2]] = True
    s = vox(swept)
    return float(occ[s[:, 0], s[:, 1], s[:, 2]].sum() / len(swept))


def test_collision_matches_brute_force_reference():
    rng = np.random.default_rng(0)
    col = VoxelCollision()
    for _ in range(5):
        action = rng.uniform([-0.25, -0.25, 0.0], [0.25, 0.25, 0.2], (200, 3)).astype(np.float32)
        anchor = rng.uniform([-0.1, -0.1, 0.0], [0.1, 0.1, 0.3], (300, 3)).astype(np.float32)
        grid = col.anchor_grid(anchor)
        assert col.ratio(action, grid) == pytest.approx(
            brute_force_ratio(action, anchor, col.config), abs=0.02
        )


def test_collision_pick_high_under_another_block_drop_high_on_overlap_low_when_free():
    col = VoxelCollision()
    bottom = box_points((0.0, 0.0, BLOCK / 2))
    top = box_points((0.0, 0.0, 1.5 * BLOCK))
    grid = col.anchor_grid(top)
    pick = float(col.ratio(bottom, grid))
    assert pick > 0.1  # SPOT's original implementation: ~0.2 for a block under a block
    free_grid = col.anchor_grid(box_points((0.15, 0.15, BLOCK / 2)))
    assert col.ratio(bottom, free_grid) < 1e-9  # nothing above or around it
    moves = np.stack([se3.make_transform(translation=t) for t in ([0.137, 0.143, 0], [-0.15, 0.1, 0])])
    drops = col.ratio(np.einsum("kij,nj->kni", moves[:, :3, :3], bottom) + moves[:, None, :3, 3], free_grid)
    assert drops.shape == (2,)
    assert drops[0] > 0.04 and drops[1] < 1e-9  # overlapping drop (hollow, face-sampled boxes) vs. free drop
    assert CollisionConfig(table_z=0.6).lower[2] == pytest.approx(0.475)


def test_collision_bounds_follow_table_height_and_centre():
    cfg = CollisionConfig(table_z=0.625, centre_xy=(0.3, 0.0))
    col = VoxelCollision(cfg)
    a = box_points((0.3, 0.0, 0.625 + BLOCK / 2))
    b = box_points((0.3, 0.0, 0.625 + 1.5 * BLOCK))
    assert col.ratio(a, col.anchor_grid(b)) > 0.1
    assert VoxelCollision().ratio(a, VoxelCollision().anchor_grid(b)) == 0.0  # outside the default grid


# --- block stacking -------------------------------------------------------------------------------
def test_block_stacking_heuristic_counts_blocks_out_of_place():
    task = get_task("SpotBlockStacking-v1").make_goal()
    spread = block_scene({"red_block": (-0.1, 0, 0), "green_block": (0.0, 0.1, 0), "blue_block": (0.1, 0, 0)})
    assert task.heuristic(spread) == 2 and not task.goal(spread)  # paper example
    goal = block_scene({"blue_block": (0, 0, 0), "green_block": (0, 0, 1), "red_block": (0, 0, 2)})
    assert task.heuristic(goal) == 0 and task.goal(goal)
    wrong = block_scene({"red_block": (0, 0, 0), "green_block": (0, 0, 1), "blue_block": (0, 0, 2)})
    assert task.heuristic(wrong) == 3
    half = block_scene({"blue_block": (0, 0, 0), "red_block": (0, 0, 1), "green_block": (0.1, 0, 0)})
    assert BlockStackingGoal(heuristic_kind="out_of_place").heuristic(half) == 2
    assert task.heuristic(half) == 3  # red is in green's way: off, then back on top
    # a configurable goal order makes the "wrong" stack right
    assert BlockStackingGoal(stacks=[["blue_block", "green_block", "red_block"]]).goal(wrong)


def test_block_stacking_goal_with_five_blocks_in_two_stacks():
    stacks = [["red_block", "green_block", "blue_block"], ["purple_block", "yellow_block"]]
    task = BlockStackingGoal(stacks=stacks)
    done = block_scene(
        {
            "blue_block": (0, 0, 0),
            "green_block": (0, 0, 1),
            "red_block": (0, 0, 2),
            "yellow_block": (0.15, 0, 0),
            "purple_block": (0.15, 0, 1),
        }
    )
    assert task.goal(done) and task.heuristic(done) == 0
    assert not BlockStackingGoal(stacks=[[c for st in stacks for c in st]]).goal(done)  # one stack of five
    # purple beside yellow instead of on it, red on purple: purple out, red out and on a block of the
    # other stack (not its own goal support), so one move each
    apart = block_scene(
        {
            "blue_block": (0, 0, 0),
            "green_block": (0, 0, 1),
            "red_block": (0.3, 0, 1),
            "yellow_block": (0.15, 0, 0),
            "purple_block": (0.3, 0, 0),
        }
    )
    assert task.heuristic(apart) == 2 and not task.goal(apart)


def test_block_stacking_tolerances_and_table_height():
    task = BlockStackingGoal()
    near = block_scene({"blue_block": (0, 0, 0), "green_block": (0.01, 0, 1), "red_block": (0.01, 0, 2)})
    far = block_scene({"blue_block": (0, 0, 0), "green_block": (0.02, 0, 1), "red_block": (0.02, 0, 2)})
    assert task.goal(near) and not task.goal(far)
    paper = BlockStackingGoal(heuristic_kind="out_of_place")
    assert paper.heuristic(far) == 2  # blue in place, green 2 cm off -> green and red out of place
    assert (
        BlockStackingGoal(table_z=0.03, heuristic_kind="out_of_place").heuristic(near) == 3
    )  # the bottom block is not at this table height
    # moves: red sits on green, which must be re-placed first -> red leaves and comes back
    assert task.heuristic(far) == 3
    assert BlockStackingGoal(table_z=0.03).heuristic(near) == 5
    # score: better aligned stacks score higher
    assert task.score(
        block_scene({"blue_block": (0, 0, 0), "green_block": (0, 0, 1), "red_block": (0, 0, 2)})
    ) > (task.score(near))


def test_block_stacking_moves_heuristic_is_the_plan_length_of_an_inverted_stack():
    # green on the table, red on green, blue on red; goal red / green / blue (top -> bottom): 4 moves
    # (blue down, red off, green onto blue, red onto green); the paper's count says 3
    inverted = block_scene({"green_block": (0, 0, 0), "red_block": (0, 0, 1), "blue_block": (0, 0, 2)})
    assert BlockStackingGoal().heuristic(inverted) == 4
    assert BlockStackingGoal(heuristic_kind="out_of_place").heuristic(inverted) == 3
    # blue in place, red on blue, green on red: green and red both leave and come back (4 moves)
    wrong_middle = block_scene({"blue_block": (0, 0, 0), "red_block": (0, 0, 1), "green_block": (0, 0, 2)})
    assert BlockStackingGoal().heuristic(wrong_middle) == 4
    # green 2 cm off on a placed blue, red elsewhere on the table: one move each
    off = block_scene({"blue_block": (0, 0, 0), "green_block": (0.02, 0, 1), "red_block": (0.2, 0, 0)})
    assert BlockStackingGoal().heuristic(off) == 2
    with pytest.raises(ValueError, match="heuristic_kind"):
        BlockStackingGoal(heuristic_kind="nope")


def test_block_stacking_batched_evaluate_matches_single():
    task = BlockStackingGoal()
    clouds = [
        block_scene({"red_block": (-0.1, 0, 0), "green_block": (0.0, 0.1, 0), "blue_block": (0.1, 0, 0)}),
        block_scene({"blue_block": (0, 0, 0), "green_block": (0, 0, 1), "red_block": (0, 0, 2)}),
    ]
    ids = clouds[0].movable_ids
    ctx = task.prepare(clouds[0], ids)
    v = task.evaluate(np.stack([c.object_bounds(ids) for c in clouds]), ctx)
    assert v.heuristic.tolist() == [task.heuristic(c) for c in clouds] == [2.0, 0.0]
    assert v.goal.tolist() == [False, True]


# --- table bussing --------------------------------------------------------------------------------
def bussing(cup_xy=(0.08, 0.0), bowl_xy=(0.0, 0.0), plate2_xy=(0.0, 0.0)):
    return make_cloud(
        [
            ("plate", tableware("plate", 0.0, 0.0)),
            ("plate", tableware("plate", *plate2_xy, z0=0.02)),
            ("bowl", tableware("bowl", *bowl_xy, z0=0.04)),
            ("cup", tableware("cup", *cup_xy, z0=0.1)),
        ]
    )


def test_table_bussing_goal_uses_thresholds_not_h_zero():
    task = get_task("SpotTableBussing-v1").make_goal(heuristic_kind="distance")  # the paper's heuristic
    ok = bussing(cup_xy=(0.08, 0.0))
    h, goal, score = task.evaluate_cloud(ok)
    assert goal and h == pytest.approx(0.08, abs=1e-3) and score == pytest.approx(-h)
    assert not task.goal(bussing(cup_xy=(0.1, 0.0)))  # cup beyond 0.09
    assert not task.goal(bussing(bowl_xy=(0.07, 0.0)))  # bowl beyond 0.06
    assert task.goal(bussing(bowl_xy=(0.05, 0.0)))
    far = bussing(cup_xy=(0.2, 0.1), bowl_xy=(-0.2, 0.0), plate2_xy=(0.1, -0.1))
    far_dist = np.hypot(0.2, 0.1) + 0.2 + np.hypot(0.1, 0.1)
    assert task.heuristic(far) == pytest.approx(far_dist, abs=2e-3)


def test_table_bussing_moves_heuristic_counts_objects_still_to_move():
    task = get_task("SpotTableBussing-v1").make_goal()  # default: moves
    h, goal, score = task.evaluate_cloud(bussing(cup_xy=(0.08, 0.0)))
    assert goal and h == pytest.approx(0.1 * 0.08 / 3, abs=1e-3) and score == pytest.approx(-0.08, abs=1e-3)
    assert task.heuristic(bussing(cup_xy=(0.1, 0.0))) == pytest.approx(1 + 0.1 * 0.1 / 3, abs=1e-3)
    far = bussing(cup_xy=(0.2, 0.1), bowl_xy=(-0.2, 0.0), plate2_xy=(0.1, -0.1))
    far_dist = np.hypot(0.2, 0.1) + 0.2 + np.hypot(0.1, 0.1)
    assert task.heuristic(far) == pytest.approx(3 + 0.1 * far_dist / 3, abs=2e-3)
    with pytest.raises(ValueError, match="heuristic_kind"):
        get_task("SpotTableBussing-v1").make_goal(heuristic_kind="nope")


def test_table_bussing_moves_heuristic_counts_what_lies_on_a_reference_off_the_table():
    """Bowl, plate, reference plate, cup, bottom to top: the cup leaves, the reference goes to the table,
    then the plate, the bowl and the cup come onto it (5 moves)."""
    task = get_task("SpotTableBussing-v1").make_goal()
    tower = make_cloud(
        [
            ("plate", tableware("plate", 0.0, 0.0, z0=0.08)),
            ("plate", tableware("plate", 0.0, 0.0, z0=0.06)),
            ("bowl", tableware("bowl", 0.0, 0.0)),
            ("cup", tableware("cup", 0.0, 0.0, z0=0.1)),
        ]
    )
    assert int(task.heuristic(tower)) == 5
    cup_off = make_cloud(
        [
            ("plate", tableware("plate", 0.0, 0.0, z0=0.08)),
            ("plate", tableware("plate", 0.0, 0.0, z0=0.06)),
            ("bowl", tableware("bowl", 0.0, 0.0)),
            ("cup", tableware("cup", 0.3, 0.0)),
        ]
    )
    assert int(task.heuristic(cup_off)) == 4


def test_table_bussing_moves_heuristic_counts_a_cup_that_blocks_what_is_still_to_come():
    """A cup on the reference with the bowl still on the table: by the stacking rule nothing but a cup goes
    on a cup, so the cup leaves and comes back around the bowl's move (3 moves, not 1); a cup in the bowl
    off the reference must leave it first (3, not 2)."""
    task = get_task("SpotTableBussing-v1").make_goal()
    cup_first = make_cloud(
        [
            ("plate", tableware("plate", 0.0, 0.0)),
            ("plate", tableware("plate", 0.0, 0.0, z0=0.02)),
            ("bowl", tableware("bowl", 0.3, 0.0)),
            ("cup", tableware("cup", 0.0, 0.0, z0=0.04)),
        ]
    )
    assert int(task.heuristic(cup_first)) == 3
    assert int(get_task("SpotTableBussing-v1").make_goal(rule_blockers=False).heuristic(cup_first)) == 1
    assert int(task.heuristic(bussing(cup_xy=(0.3, 0.2), bowl_xy=(-0.3, 0.0)))) == 2  # both off: no blocker
    assert int(task.heuristic(bussing(cup_xy=(0.0, 0.0), bowl_xy=(0.3, 0.0)))) == 3  # the cup above the plate
    # the cup in the bowl, both off the reference: the cup leaves the bowl, the bowl goes on, the cup follows
    cup_in_bowl = make_cloud(
        [
            ("plate", tableware("plate", 0.0, 0.0)),
            ("plate", tableware("plate", 0.0, 0.0, z0=0.02)),
            ("bowl", tableware("bowl", 0.3, 0.0)),
            ("cup", tableware("cup", 0.3, 0.0, z0=0.01)),
        ]
    )
    assert int(task.heuristic(cup_in_bowl)) == 3


def test_table_bussing_reference_plate_and_override():
    cloud = bussing(cup_xy=(0.0, 0.0), bowl_xy=(0.0, 0.0), plate2_xy=(0.05, 0.0))
    assert TableBussingGoal().goal(cloud)  # reference = plate #0, plate #1 is 5 cm off
    h_ref1 = TableBussingGoal(reference_id=1, heuristic_kind="distance").heuristic(cloud)
    assert h_ref1 == pytest.approx(0.15, abs=2e-3)  # three objects 5 cm from plate #1
    with pytest.raises(CloudError, match="plate or bowl"):
        TableBussingGoal().heuristic(make_cloud([("cup", tableware("cup", 0, 0))]))


# --- constrained packing --------------------------------------------------------------------------
def test_shelf_surface_estimate():
    from planner_synthetic import shelf_points

    s = estimate_support_surface(shelf_points(0.15))
    assert s.z == pytest.approx(0.15, abs=0.005)
    assert s.xy_min[0] == pytest.approx(0.05, abs=0.01) and s.xy_max[1] == pytest.approx(0.15, abs=0.01)


def _walled_board(z: float, covered: float) -> np.ndarray:
    """A 20 x 30 cm board at ``z`` on legs with 3 cm walls on three sides (more wall than visible board
    once blocks cover it); blocks hide every board point more than ``covered`` m inside the outline."""
    from planner_synthetic import shelf_points

    pts = shelf_points(z).astype(np.float64)
    board = np.isclose(pts[:, 2], z)
    x, y = pts[:, 0], pts[:, 1]
    wall = board & ((x > 0.245) | (np.abs(y) > 0.145))
    walls = np.concatenate([pts[wall] + [0.0, 0.0, h] for h in (0.01, 0.02, 0.03)])
    inside = (x > 0.05 + covered) & (x < 0.25 - covered) & (np.abs(y) < 0.15 - covered)
    return np.concatenate([pts[~(board & inside)], walls])


def test_shelf_surface_is_the_board_not_the_wall_tops_and_is_remembered_when_hidden():
    s = estimate_support_surface(_walled_board(0.12, covered=0.04))  # a ring of board shows between blocks
    assert s.z == pytest.approx(0.12, abs=0.003)
    hidden = _walled_board(0.12, covered=0.0)
    with pytest.raises(HiddenSurfaceError, match="hide"):
        estimate_support_surface(hidden)
    memory = SurfaceMemory()
    with pytest.raises(HiddenSurfaceError):
        memory(hidden)
    seen = memory(_walled_board(0.12, covered=0.1))  # the empty board
    assert memory(hidden) == seen and seen.z == pytest.approx(0.12, abs=0.003)


def test_packing_heuristic_and_goal():
    task = get_task("SpotConstrainedPacking-v1").make_goal()
    done = packing_scene({0: (0.1, -0.1), 1: (0.1, 0.0), 2: (0.2, 0.1)}, {})
    assert task.goal(done) and task.heuristic(done) == 0
    one_off = packing_scene({0: (0.1, -0.1), 1: (0.1, 0.0)}, {2: (-0.15, 0.0)})
    h = task.heuristic(one_off)
    assert not task.goal(one_off) and 1.0 < h < 1.1
    two_off = packing_scene({0: (0.1, -0.1)}, {1: (-0.15, 0.1), 2: (-0.15, -0.1)})
    assert 2.0 < task.heuristic(two_off) < 2.1
    # a block stacked on a shelved block is not "on the shelf"
    stacked = make_cloud(
        [
            ("block_0", box_points((0.1, 0.0, 0.15 + BLOCK / 2))),
            ("block_1", box_points((0.1, 0.0, 0.15 + 1.5 * BLOCK))),
        ],
        extra=[(-2, __import__("planner_synthetic").shelf_points(0.15))],
    )
    assert not task.goal(stacked) and task.heuristic(stacked) >= 1
    # explicit shelf parameters override the estimate
    assert ConstrainedPackingGoal(shelf_z=0.2, shelf_xy_min=(0, -1), shelf_xy_max=(1, 1)).heuristic(done) >= 3


def test_missing_object_errors_name_the_object():
    cloud = block_scene({"red_block": (-0.1, 0, 0), "green_block": (0.0, 0.1, 0), "blue_block": (0.1, 0, 0)})
    occluded = cloud.select(cloud.object_ids != 0)  # red_block fully occluded, still in classes
    with pytest.raises(CloudError, match="red_block#0 has no visible points"):
        BlockStackingGoal().heuristic(occluded)
    with pytest.raises(CloudError, match="no yellow_block"):
        BlockStackingGoal(stacks=[["yellow_block", "blue_block"]]).heuristic(cloud)


def test_action_ratios_on_a_cloud():
    from planner_synthetic import scene_of_length

    cloud = scene_of_length(4)  # green on red on blue
    col = VoxelCollision()
    lift_red = se3.make_transform(translation=[0.2, 0.2, -BLOCK])
    pick, drop = col.action_ratios(cloud, 0, lift_red)  # red has green on top
    assert pick > 0.1 and drop == 0.0
    pick, drop = col.action_ratios(cloud, 1, se3.make_transform(translation=[0.2, 0.2, -2 * BLOCK]))
    assert pick < 0.03 and drop == 0.0  # green is free (only the shared contact layer)


def test_packing_footprint_must_lie_on_the_board():
    edge = packing_scene({0: (0.24, 0.0)}, {})  # centre on the board, footprint 1.5 cm over the edge
    assert not ConstrainedPackingGoal().goal(edge)
    assert ConstrainedPackingGoal(footprint=False).goal(edge)
    assert ConstrainedPackingGoal().goal(packing_scene({0: (0.22, 0.0)}, {}))


def test_lowered_over_flags_a_bowl_lowered_around_a_cup_but_not_nesting_or_its_host():
    from spot_maniskill.planners.collision import lowered_over

    plate = np.array([[-0.11, -0.11, 0.0], [0.11, 0.11, 0.025]])
    cup = np.array([[-0.04, -0.04, 0.005], [0.04, 0.04, 0.085]])  # standing on the plate's floor
    bowl_on_plate = np.array([[-0.07, -0.07, 0.005], [0.07, 0.07, 0.065]])
    candidates = {  # column 0 is placed; columns 1, 2 stay; host is where column 0 rests
        "bowl around the cup": ((bowl_on_plate, plate, cup), 1),
        "bowl on the plate, cup beside it": ((bowl_on_plate, plate, cup + [0.2, 0.0, 0.0]), 1),
        "cup into a bowl on the plate": ((cup + [0, 0, 0.004], plate, bowl_on_plate), 2),
        "plate nested on a plate": ((plate + [0, 0, 0.005], plate, cup + [0.3, 0.0, 0.0]), 1),
        "bowl on the table around a cup": (
            (bowl_on_plate - [0, 0, 0.005], cup - [0, 0, 0.005], plate + [0.3, 0, 0]),
            -1,
        ),
        # a plate lying on a bowl's rim, seen from above: its lowest visible point is above the cup's bottom
        "cup onto a lid plate": ((cup + [0, 0, 0.064], bowl_on_plate, plate + [0, 0, 0.0695]), 1),
        "cup into a bowl on a raised plate": (
            (cup + [0, 0, 0.009], plate + [0, 0, 0.005], bowl_on_plate + [0, 0, 0.005]),
            2,
        ),
    }
    boxes = np.stack([np.stack(b) for b, _ in candidates.values()])  # (7, 3, 2, 3)
    host = np.array([h for _, h in candidates.values()])
    hit = lowered_over(boxes, 0, gap=0.01, host=host)
    assert dict(zip(candidates, hit.tolist(), strict=True)) == {
        "bowl around the cup": True,
        "bowl on the plate, cup beside it": False,
        "cup into a bowl on the plate": False,
        "plate nested on a plate": False,
        "cup onto a lid plate": False,
        "bowl on the table around a cup": True,
        "cup into a bowl on a raised plate": False,
    }


def test_lowered_under_flags_placements_into_or_under_a_raised_object():
    from spot_maniskill.planners.collision import lowered_under

    raised = np.array([[-0.1, -0.1, 0.06], [0.1, 0.1, 0.09]])  # a plate lying on a bowl's rim
    candidates = {
        "under its rim": ([0.05, -0.1, 0.0], [0.25, 0.1, 0.03]),
        "beside it": ([0.12, -0.1, 0.0], [0.32, 0.1, 0.03]),
        "touching its edge": ([0.095, -0.1, 0.0], [0.295, 0.1, 0.03]),
        "on top of it": ([-0.1, -0.1, 0.09], [0.1, 0.1, 0.12]),
    }
    boxes = np.stack([np.stack([np.array(c), raised]) for c in candidates.values()])  # (4, 2, 2, 3)
    hit = lowered_under(boxes, 0, depth=0.01, gap=0.01)
    assert dict(zip(candidates, hit.tolist(), strict=True)) == {
        "under its rim": True,
        "beside it": False,
        "touching its edge": False,
        "on top of it": False,
    }


class _UnderThenBeside:
    """Fixture: proposes the cup first under the raised plate's rim, then on free table."""

    def suggest(self, cloud, object_ids, k, rng):
        out = []
        for oid in object_ids:
            c = cloud.object_bounds([oid])[0].mean(axis=0)
            spots = [(0.16, 0.0), (-0.2, -0.2), (-0.25, 0.05)] if oid == 2 else []
            Ts = [se3.make_transform(translation=[x - c[0], y - c[1], 0.0]) for x, y in spots][:k]
            out.append((np.array(Ts).reshape(-1, 4, 4), np.full(len(Ts), 1.0 / max(len(Ts), 1))))
        return out


def test_bussing_planner_drops_placements_under_a_raised_plate_and_keeps_k_feasible():
    from spot_maniskill.pipeline import build_planner
    from spot_maniskill.planners.interfaces import UniformObjectSuggester, ZeroDeviation

    cloud = make_cloud(
        [
            ("bowl", tableware("bowl", 0.25, 0.0)),
            ("plate", tableware("plate", 0.25, 0.0, z0=0.06)),
            ("cup", tableware("cup", -0.2, 0.2)),
        ]
    )
    for max_overhang, expect in ((0.01, 2), (None, 2)):
        grid = {"size_xy": 0.8, "max_overhang": max_overhang}
        planner = build_planner(
            "SpotTableBussing-v1",
            planner="spot",
            placement=_UnderThenBeside(),
            object_suggester=UniformObjectSuggester(),
            deviation=ZeroDeviation(),
            k=2,
            collision=CollisionConfig(**grid),
        )
        search = planner.search(cloud)
        cups = [n for n in search.expand_root() if n.moved == 2]
        xs = sorted(round(float(n.T[0, 3]), 3) for n in cups)
        assert len(cups) == expect
        if max_overhang is None:  # the first two as proposed, the one under the rim included
            assert xs == [round(-0.2 - (-0.2), 3), round(0.16 + 0.2, 3)]
        else:  # the one under the rim dropped, the next feasible one taken instead
            assert xs == [round(-0.25 + 0.2, 3), round(-0.2 + 0.2, 3)]
            assert search.stats.overhang_pruned == 1


def test_rests_on_names_the_dish_underneath_stacked_or_nested():
    from spot_maniskill.planners.collision import rests_on

    boxes = np.array(
        [
            [[-0.11, -0.11, 0.0], [0.11, 0.11, 0.03]],  # 0 plate on the table
            [[-0.075, -0.075, 0.01], [0.075, 0.075, 0.075]],  # 1 bowl on the plate's floor
            [[-0.07, -0.07, 0.03], [0.07, 0.07, 0.095]],  # 2 bowl nested in bowl 1, on its wall
            [[-0.038, -0.038, 0.04], [0.038, 0.038, 0.125]],  # 3 cup in bowl 2
            [[0.2, 0.2, 0.0], [0.27, 0.27, 0.085]],  # 4 cup on the table
            [[0.16, 0.16, 0.085], [0.31, 0.31, 0.15]],  # 5 bowl on cup 4
        ]
    )[None]
    assert [int(rests_on(boxes, j)[0]) for j in range(6)] == [-1, 0, 1, 2, -1, 4]


class _OntoCupThenPlate:
    """Fixture: proposes the bowl first onto the cup's top, then into the plate, then onto free table."""

    def suggest(self, cloud, object_ids, k, rng):
        out = []
        for oid in object_ids:
            lo, hi = cloud.object_bounds([oid])[0]
            spots = [(-0.2, 0.2, 0.09), (0.25, 0.0, 0.005), (-0.25, -0.25, 0.0)] if oid == 2 else []
            c = 0.5 * (lo + hi)
            Ts = [se3.make_transform(translation=[x - c[0], y - c[1], z - lo[2]]) for x, y, z in spots][:k]
            out.append((np.array(Ts).reshape(-1, 4, 4), np.full(len(Ts), 1.0 / max(len(Ts), 1))))
        return out


def test_bussing_planner_drops_a_bowl_onto_a_cup_by_the_tasks_class_rule():
    from spot_maniskill.pipeline import build_planner
    from spot_maniskill.planners.interfaces import UniformObjectSuggester, ZeroDeviation
    from spot_maniskill.tasks.table_bussing.rules import ACCEPTS

    cloud = make_cloud(
        [
            ("plate", tableware("plate", 0.25, 0.0)),
            ("cup", tableware("cup", -0.2, 0.2)),
            ("bowl", tableware("bowl", -0.2, -0.2)),
        ]
    )
    for accepts in (ACCEPTS, None):
        planner = build_planner(
            "SpotTableBussing-v1",
            planner="spot",
            placement=_OntoCupThenPlate(),
            object_suggester=UniformObjectSuggester(),
            deviation=ZeroDeviation(),
            k=2,
            collision=CollisionConfig(size_xy=0.8, accepts=accepts),
        )
        search = planner.search(cloud)
        bowls = [n for n in search.expand_root() if n.moved == 2]
        xs = sorted(round(float(n.T[0, 3]) - 0.2, 3) for n in bowls)  # target x of the bowl's centre
        if accepts is None:  # onto the cup and into the plate, as proposed
            assert xs == [-0.2, 0.25] and search.stats.host_pruned == 0
        else:  # the cup carries nothing: the next proposal, free table, instead
            assert xs == [-0.25, 0.25] and search.stats.host_pruned == 1


def test_disc_host_and_off_centre_read_round_footprints():
    from spot_maniskill.planners.collision import disc_host, off_centre, rests_on

    def box(x, y, r, z0, h):
        return [[x - r, y - r, z0], [x + r, y + r, z0 + h]]

    plate, cup = box(0.0, 0.0, 0.11, 0.0, 0.03), box(0.4, 0.0, 0.038, 0.0, 0.085)
    radii = np.array([0.11, 0.038, 0.075])
    placed = {  # the bowl (column 2), each placement with (disc host, off centre)
        "in the plate, centred": (box(0.003, 0.0, 0.075, 0.006, 0.065), 0, False),
        "in the plate, on its lip": (box(0.08, 0.0, 0.075, 0.02, 0.065), 0, True),
        "on the table, edge over the plate's lip": (box(0.17, 0.0, 0.075, 0.0, 0.065), 0, True),
        "edge on the cup's rim": (box(0.46, 0.0, 0.075, 0.085, 0.065), 1, True),
        "on the table, 1 cm from the cup": (box(0.523, 0.0, 0.075, 0.0, 0.065), -1, False),
    }
    boxes = np.array([[plate, cup, b] for b, _, _ in placed.values()])
    host = disc_host(boxes, radii, 2)
    assert host.tolist() == [h for _, h, _ in placed.values()]
    assert off_centre(boxes, radii, 2, host, 0.005).tolist() == [o for _, _, o in placed.values()]
    # the box rule misses both edge cases: the bowl's centre is over neither the plate's nor the cup's box
    assert rests_on(boxes, 2)[[2, 3]].tolist() == [-1, -1]


class _Spots:
    """Fixture: proposes object ``oid`` at the given (x, y, bottom z) spots, in order; nothing else moves."""

    def __init__(self, oid: int, spots: list[tuple[float, float, float]]) -> None:
        self.oid, self.spots = oid, spots

    def suggest(self, cloud, object_ids, k, rng):
        out = []
        for oid in object_ids:
            lo, hi = cloud.object_bounds([oid])[0]
            c = 0.5 * (lo + hi)
            spots = self.spots if oid == self.oid else []
            Ts = [se3.make_transform(translation=[x - c[0], y - c[1], z - lo[2]]) for x, y, z in spots][:k]
            out.append((np.array(Ts).reshape(-1, 4, 4), np.full(len(Ts), 1.0 / max(len(Ts), 1))))
        return out


@pytest.mark.parametrize(
    "moved, spots, kept_x",
    [
        # the cup on the plate's rim (its centre over the plate's box), centred on the plate, on the table
        (1, [(0.34, 0.0, 0.02), (0.25, 0.0, 0.02), (0.0, -0.25, 0.0)], [0.0, 0.25]),
        # the bowl with its edge on the cup's rim (centre beside the cup's box), into the plate, on the table
        (2, [(-0.14, 0.2, 0.09), (0.25, 0.0, 0.02), (0.0, -0.25, 0.0)], [0.0, 0.25]),
    ],
    ids=["cup-on-plate-rim", "bowl-edge-on-cup"],
)
def test_bussing_planner_drops_placements_off_their_hosts_footprint(moved, spots, kept_x):
    from spot_maniskill.pipeline import build_planner
    from spot_maniskill.planners.interfaces import UniformObjectSuggester, ZeroDeviation
    from spot_maniskill.tasks.table_bussing.rules import ACCEPTS

    cloud = make_cloud(
        [
            ("plate", tableware("plate", 0.25, 0.0)),
            ("cup", tableware("cup", -0.2, 0.2)),
            ("bowl", tableware("bowl", -0.2, -0.2)),
        ]
    )
    start_x = -0.2
    for tol in (None, 0.005):
        planner = build_planner(
            "SpotTableBussing-v1",
            planner="spot",
            placement=_Spots(moved, spots),
            object_suggester=UniformObjectSuggester(),
            deviation=ZeroDeviation(),
            k=2,
            collision=CollisionConfig(size_xy=0.8, accepts=ACCEPTS, support_tolerance=tol),
        )
        search = planner.search(cloud)
        xs = sorted(round(float(n.T[0, 3]) + start_x, 3) for n in search.expand_root() if n.moved == moved)
        pruned = search.stats.host_pruned + search.stats.off_centre_pruned
        if tol is None:  # the first two, as proposed
            assert xs == sorted(round(x, 3) for x, _, _ in spots[:2]) and pruned == 0
        else:  # the one off its host dropped, the next feasible one taken instead
            assert xs == kept_x and pruned == 1


def test_bussing_task_checks_centred_support_as_a_named_prior():
    bussing = get_task("SpotTableBussing-v1")
    assert bussing.collision_fields()["support_tolerance"] == pytest.approx(0.005)
    assert "support_tolerance" not in bussing.collision_fields({"centred_support"})
    assert bussing.collision_fields({"class_rules"}).get("accepts") is None
    assert "support_tolerance" not in get_task("SpotBlockStacking-v1").collision_fields()
