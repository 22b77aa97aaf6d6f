"""Shelf-packing compaction of placements (`tasks.constrained_packing.compaction.compact_on_board`, also
the oracle's `ShelfPacker`) on synthetic clouds of the packing env's walled shelf, and the symmetric-yaw
estimate that the yaw snap reads."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from planner_synthetic import box_points, make_cloud, packing_scene

from spot_maniskill import se3
from spot_maniskill.cloud import SHELF_ID
from spot_maniskill.learning import ops
from spot_maniskill.learning.refinement import merge_duplicates
from spot_maniskill.learning.suggesters import LearnedPlacementSuggester
from spot_maniskill.pipeline import build_planner
from spot_maniskill.planners.interfaces import UniformObjectSuggester, ZeroDeviation
from spot_maniskill.planners.oracles import GeometricPlacementOracle, OracleConfig
from spot_maniskill.shapes import footprint_yaw, object_corners, oriented_box, symmetric_yaw
from spot_maniskill.task import get_task
from spot_maniskill.tasks.constrained_packing.compaction import (
    ShelfCompaction,
    ShelfCompactionRefiner,
    board_placement,
    compact_on_board,
    estimate_free_board,
)

PACKING = "SpotConstrainedPacking-v1"
# `tasks.shelf.ShelfConfig` defaults (not imported: that module pulls in SAPIEN): free board
# x in [-0.10, 0.06] (open front at -x, back wall at +x), y in [-0.09, 0.09], top z = 0.12.
BOARD_LO, BOARD_HI, TOP, WALL_T, WALL_H = np.array([-0.10, -0.09]), np.array([0.06, 0.09]), 0.12, 0.01, 0.03
# scene 000's block sizes (x, y, z)
SIZES = [
    (0.0727, 0.0490, 0.0412),
    (0.0603, 0.0572, 0.0674),
    (0.0721, 0.0559, 0.0563),
    (0.0787, 0.0572, 0.0401),
]
CFG = ShelfCompaction()


def walled_shelf_points() -> np.ndarray:
    """Board, back wall and side walls of the packing shelf as face samples (~5 mm apart)."""
    lo, hi = BOARD_LO - [0.0, WALL_T], BOARD_HI + WALL_T
    mid, outer = 0.5 * (lo + hi), hi - lo
    wz = TOP + WALL_H / 2
    parts = [
        ((mid[0], mid[1], TOP - 0.01), (outer[0], outer[1], 0.02)),
        ((hi[0] - WALL_T / 2, mid[1], wz), (WALL_T, outer[1], WALL_H)),
        ((mid[0], hi[1] - WALL_T / 2, wz), (outer[0], WALL_T, WALL_H)),
        ((mid[0], lo[1] + WALL_T / 2, wz), (outer[0], WALL_T, WALL_H)),
    ]
    return np.concatenate([face_samples(c, s) for c, s in parts])


def face_samples(centre, size, spacing=0.005) -> np.ndarray:
    """Top and side faces of an axis-aligned box sampled ``spacing`` apart (uniform density, as a camera
    sees them)."""
    c, h = np.asarray(centre, dtype=float), 0.5 * np.asarray(size, dtype=float)
    out = []
    for axis, sign in ((2, 1), (0, 1), (0, -1), (1, 1), (1, -1)):
        u, v = [a for a in range(3) if a != axis]
        gu, gv = (np.linspace(-h[a], h[a], max(2, int(np.ceil(2 * h[a] / spacing)) + 1)) for a in (u, v))
        U, V = np.meshgrid(gu, gv, indexing="ij")
        f = np.zeros((U.size, 3))
        f[:, u], f[:, v], f[:, axis] = U.ravel(), V.ravel(), sign * h[axis]
        out.append(f + c)
    return np.concatenate(out).astype(np.float32)


def packing_cloud(on_board: dict[int, tuple[float, float]] | None = None):
    """The four blocks of `SIZES` (class ``block``): those in ``on_board`` centred at (x, y) on the board
    with their grasp (shorter) side along x, the others on the table beside the shelf at yaw 0.4 rad."""
    on_board = on_board or {}
    table = {0: (-0.2, -0.3), 1: (-0.08, -0.25), 2: (-0.19, 0.29), 3: (0.01, 0.32)}
    objs = []
    for i, s in enumerate(SIZES):
        if i in on_board:
            x, y = on_board[i]
            objs.append(("block", box_points((x, y, TOP + s[2] / 2), s, yaw=np.pi / 2, per_edge=12)))
        else:
            x, y = table[i]
            objs.append(("block", box_points((x, y, s[2] / 2), s, yaw=0.4, per_edge=12)))
    return make_cloud(objs, extra=[(SHELF_ID, walled_shelf_points())])


def footprint(cloud, oid, T):
    c = se3.apply(T, object_corners(cloud, [oid])[0])
    return c.min(axis=0), c.max(axis=0)


def loose(cloud, oid, xy, yaw, lift=0.01):
    """A sloppy proposal: block ``oid`` over ``xy`` at ``yaw``, ``lift`` above the board."""
    box = oriented_box(cloud.object_points(oid))
    bottom = box.corners()[:, 2].min()
    return se3.yaw_about(box.centre, yaw, np.r_[np.asarray(xy) - box.centre[:2], TOP + lift - bottom])


def separated(a, b, gx, gy):
    """Footprints (lo, hi) a and b at least gx apart in x or gy apart in y."""
    return (
        a[0][0] >= b[1][0] + gx
        or b[0][0] >= a[1][0] + gx
        or a[0][1] >= b[1][1] + gy
        or b[0][1] >= a[1][1] + gy
    )


def test_free_board_from_walled_shelf():
    board = estimate_free_board(walled_shelf_points())
    assert board.z == pytest.approx(TOP, abs=1e-3)
    assert board.walls == (False, True, True, True) and board.back == 1
    assert np.allclose(board.xy_min, BOARD_LO, atol=0.003) and np.allclose(board.xy_max, BOARD_HI, atol=0.003)
    # walls' inner faces are found from inside: never beyond the true faces
    assert board.xy_max[0] <= BOARD_HI[0] + 1e-6 and board.xy_max[1] <= BOARD_HI[1] + 1e-6
    assert board.xy_min[1] >= BOARD_LO[1] - 1e-6
    # a plain board (no walls): its extent, back defaults to +x
    plain = estimate_free_board(packing_scene({}, {0: (0.0, 0.0)}).object_points(SHELF_ID))
    assert plain.walls == (False,) * 4 and plain.back == 1


def test_compaction_moves_loose_block_flush_to_back_and_side_wall():
    cloud = packing_cloud({})
    board = estimate_free_board(cloud.object_points(SHELF_ID))
    T = loose(cloud, 2, (-0.03, 0.02), yaw=0.35)  # centre-left, 20 deg off the axes
    (Tc,), moved = compact_on_board(T[None], cloud, 2, board, CFG)
    assert moved.all()
    lo, hi = footprint(cloud, 2, Tc)
    pts = se3.apply(Tc, cloud.object_points(2).astype(np.float64))
    assert oriented_box(pts).yaw == pytest.approx(0.0, abs=1e-6)  # board axes
    assert hi[0] - lo[0] == pytest.approx(min(SIZES[2][:2]), abs=0.002)  # grasp side along x
    assert lo[2] == pytest.approx(board.z, abs=1e-6)  # resting on the board
    assert hi[0] == pytest.approx(board.xy_max[0] - CFG.finger_gap, abs=1e-6)  # back wall, finger gap
    assert hi[1] == pytest.approx(board.xy_max[1] - CFG.side_gap, abs=1e-6)  # nearer (left) wall
    assert (
        BOARD_HI[0] - hi[0] >= CFG.finger_gap - 1e-6 and BOARD_HI[1] - hi[1] >= CFG.side_gap - 1e-6
    )  # true walls
    # the proposal's side picks the wall
    (Tr,), _ = compact_on_board(loose(cloud, 2, (-0.03, -0.01), 0.1)[None], cloud, 2, board, CFG)
    assert footprint(cloud, 2, Tr)[0][1] == pytest.approx(board.xy_min[1] + CFG.side_gap, abs=1e-6)


def test_compaction_packs_against_neighbours_without_overlap():
    # blocks 0 and 3 packed in the back row, against the side walls
    x0 = BOARD_HI[0] - 0.02 - SIZES[0][1] / 2
    x3 = BOARD_HI[0] - 0.02 - SIZES[3][1] / 2
    cloud = packing_cloud(
        {0: (x0, BOARD_HI[1] - 0.008 - SIZES[0][0] / 2), 3: (x3, BOARD_LO[1] + 0.008 + SIZES[3][0] / 2)}
    )
    board = estimate_free_board(cloud.object_points(SHELF_ID))
    placed = {q: footprint(cloud, q, np.eye(4)) for q in (0, 3)}
    T = loose(cloud, 1, (-0.05, 0.03), yaw=-0.3, lift=0.03)  # sloppy, in front of block 0
    (Tc,), moved = compact_on_board(T[None], cloud, 1, board, CFG)
    assert moved.all()
    lo, hi = footprint(cloud, 1, Tc)
    assert lo[2] == pytest.approx(board.z, abs=1e-6)
    # inside the board (open front: at most the tolerance over the edge)
    assert lo[0] >= board.xy_min[0] - CFG.edge_tolerance and hi[0] <= board.xy_max[0] - CFG.finger_gap + 1e-9
    assert lo[1] >= board.xy_min[1] + CFG.side_gap - 1e-9 and hi[1] <= board.xy_max[1] + 1e-9
    # flush behind: the finger gap to the block(s) it is in front of, the side gap to the left wall
    behind = [
        q
        for q, (qlo, qhi) in placed.items()
        if qlo[1] < hi[1] + CFG.side_gap and qhi[1] > lo[1] - CFG.side_gap
    ]
    assert behind
    assert hi[0] == pytest.approx(min(placed[q][0][0] for q in behind) - CFG.finger_gap, abs=1e-6)
    assert hi[1] == pytest.approx(board.xy_max[1] - CFG.side_gap, abs=1e-6)
    for q in placed.values():
        assert separated((lo, hi), q, CFG.finger_gap - 1e-9, CFG.side_gap - 1e-9)
    # the last block then fits on the other side, clear of all three
    cloud = cloud.transform_object(1, Tc)
    placed[1] = (lo, hi)
    T = board_placement(cloud, 2, board, CFG, side=-1)
    assert T is not None
    lo2, hi2 = footprint(cloud, 2, T)
    assert lo2[0] >= board.xy_min[0] - CFG.edge_tolerance and lo2[1] >= board.xy_min[1] + CFG.side_gap - 1e-9
    for q in placed.values():
        assert separated((lo2, hi2), q, CFG.finger_gap * min(CFG.gap_scales) - 1e-9, 0.0)
    assert get_task(PACKING).make_goal().goal(cloud.transform_object(2, T))


def test_compaction_prefers_a_free_side_wall_to_a_neighbour():
    x0 = BOARD_HI[0] - 0.02 - SIZES[0][1] / 2
    cloud = packing_cloud({0: (x0, BOARD_HI[1] - 0.008 - SIZES[0][0] / 2)})  # back-left corner
    board = estimate_free_board(cloud.object_points(SHELF_ID))
    T = loose(cloud, 2, (0.0, 0.03), yaw=0.2)  # on the left, the occupied side
    (Tc,), moved = compact_on_board(T[None], cloud, 2, board, CFG)
    lo, hi = footprint(cloud, 2, Tc)
    assert moved.all() and hi[0] == pytest.approx(board.xy_max[0] - CFG.finger_gap, abs=1e-6)  # back row
    assert lo[1] == pytest.approx(board.xy_min[1] + CFG.side_gap, abs=1e-6)  # the free (right) wall
    assert footprint(cloud, 0, np.eye(4))[0][1] - hi[1] > CFG.side_gap  # the slack is between them


def test_compaction_leaves_other_proposals_and_merges_duplicates():
    cloud = packing_cloud({})
    board = estimate_free_board(cloud.object_points(SHELF_ID))
    on_table = se3.make_transform(translation=np.array([0.05, 0.05, 0.0]))
    Ts = np.stack([loose(cloud, 1, (-0.04, 0.03), 0.2), on_table, loose(cloud, 1, (0.0, 0.05), -0.4)])
    out, moved = compact_on_board(Ts, cloud, 1, board, CFG)
    assert moved.tolist() == [True, False, True]
    assert np.array_equal(out[1], on_table)
    assert np.allclose(out[0], out[2])  # both compact to the back-left corner
    merged, p = merge_duplicates(out, np.array([0.5, 0.3, 0.2]))
    assert len(merged) == 2 and p.tolist() == pytest.approx([0.7, 0.3])
    # no room: unchanged
    full = ShelfCompaction(finger_gap=0.5)
    same, moved = compact_on_board(Ts, cloud, 1, board, full)
    assert not moved.any() and np.array_equal(same, Ts)


def test_packing_compacts_learned_proposals_as_a_named_prior():
    task = get_task(PACKING)
    assert "shelf_compaction" in task.priors
    (refiner,) = task.placement_refiners()
    assert isinstance(refiner, ShelfCompactionRefiner) and refiner.config == ShelfCompaction()
    assert task.placement_refiners({"shelf_compaction"}) == []
    assert "shelf_compaction" not in get_task("SpotBlockStacking-v1").priors


def test_oracle_packs_four_blocks_with_compaction():
    cloud = packing_cloud({})
    planner = build_planner(
        PACKING,
        planner="spot",
        placement="oracle",
        object_suggester=UniformObjectSuggester(),
        deviation=ZeroDeviation(),
    )
    plan = planner.plan(cloud, np.random.default_rng(0))
    assert plan.found and plan.stats.path_length == 4
    end = plan.cloud_after(4)
    assert get_task(PACKING).make_goal().goal(end)
    boxes = [footprint(end, q, np.eye(4)) for q in range(4)]
    for a in range(4):
        assert boxes[a][0][2] == pytest.approx(TOP, abs=0.002)
        for b in range(a):
            assert separated(boxes[a], boxes[b], 0.01 - 1e-6, 0.004 - 1e-6)
    # the shelf spots were compacted: every block touches (with its gap) the back wall or a block
    ((T, _),) = GeometricPlacementOracle(get_task(PACKING).oracle).suggest(
        cloud, [0], 5, np.random.default_rng(0)
    )
    backs = [footprint(cloud, 0, t)[1][0] for t in T if footprint(cloud, 0, t)[0][2] > 0.1]
    assert backs and all(b == pytest.approx(BOARD_HI[0] - CFG.finger_gap, abs=0.003) for b in backs)
    # switched off: the grid spots again
    ((T, _),) = GeometricPlacementOracle(OracleConfig()).suggest(cloud, [0], 5, np.random.default_rng(0))
    assert len(T) == 5


def test_oracle_still_plans_on_a_plain_board():
    cloud = packing_scene({0: (0.1, -0.1)}, {1: (-0.15, 0.1), 2: (-0.15, -0.1)})
    planner = build_planner(
        PACKING,
        planner="spot",
        placement="oracle",
        object_suggester=UniformObjectSuggester(),
        deviation=ZeroDeviation(),
    )
    plan = planner.plan(cloud, np.random.default_rng(0))
    assert plan.found and plan.stats.path_length == 2
    assert get_task(PACKING).make_goal().goal(plan.cloud_after(2))


class _StubModel:
    """Stands in for the placement network: returns fixed world-frame proposals per object id."""

    def __init__(self, proposals: dict[int, np.ndarray], probs: dict[int, np.ndarray]):
        import types

        self.cfg = types.SimpleNamespace(n_action=64, n_anchor=128)
        self.proposals, self.probs, self.ids = proposals, probs, []

    def sample(self, batch, k):
        import torch

        F = batch.frame.double()
        Tw = torch.tensor(np.stack([self.proposals[i][:k] for i in self.ids]))
        return {
            "T": F[:, None] @ Tw @ torch.linalg.inv(F)[:, None],
            "prob": torch.tensor(np.stack([self.probs[i][:k] for i in self.ids])),
        }


def test_learned_suggester_applies_compaction_merge_and_fallback():
    cloud = packing_cloud()
    board = estimate_free_board(cloud.object_points(SHELF_ID))
    table_move = se3.make_transform(translation=np.array([0.0, 0.06, 0.0]))
    props = {
        1: np.stack([loose(cloud, 1, (-0.04, 0.03), 0.2), table_move, loose(cloud, 1, (0.0, 0.05), -0.4)]),
        2: np.stack([table_move, table_move @ table_move, np.eye(4)]),
    }
    probs = {1: np.array([0.5, 0.3, 0.2]), 2: np.array([0.4, 0.4, 0.2])}

    def run(compaction):
        model = _StubModel(props, probs)
        model.ids = [1, 2]
        refiners = [ShelfCompactionRefiner(compaction)] if compaction is not None else []
        s = LearnedPlacementSuggester(model, refiners=refiners)
        return s.suggest(cloud, [1, 2], 3, np.random.default_rng(0))

    (T1, p1), (T2, p2) = run(ShelfCompaction(fallback=True))
    assert len(T1) == 2 and p1.tolist() == pytest.approx([0.7, 0.3])  # the two board proposals merged
    lo, hi = footprint(cloud, 1, T1[0])
    assert hi[0] == pytest.approx(board.xy_max[0] - CFG.finger_gap, abs=1e-6)
    assert hi[1] == pytest.approx(board.xy_max[1] - CFG.side_gap, abs=1e-6)
    assert footprint(cloud, 1, T1[1])[0][2] < 0.01  # the table proposal is left alone
    assert len(T2) == 4 and p2.sum() == pytest.approx(1.0) and p2[-1] == pytest.approx(0.25)
    lo, hi = footprint(cloud, 2, T2[-1])  # the fallback: block 2 (on the +y side) to the back-left
    assert lo[2] == pytest.approx(board.z, abs=1e-6) and hi[1] == pytest.approx(
        board.xy_max[1] - CFG.side_gap
    )
    # off: the learned proposals (support-snapped only) come back one for one
    (U1, q1), (U2, _) = run(None)
    assert len(U1) == 3 and len(U2) == 3 and q1.tolist() == pytest.approx([0.5, 0.3, 0.2])
    assert footprint(cloud, 1, U1[0])[1][0] < board.xy_max[0] - 0.05  # still where the model put it


def test_symmetric_yaw_numpy_and_batched_torch_twins_agree():
    """`shapes.symmetric_yaw` (the yaw snap's estimate) and `learning.ops.symmetric_yaw` (training's,
    batched) are one estimator; `footprint_yaw` is its 4-fold box-centred r^4 case, turned to the edges."""
    rng = np.random.default_rng(0)
    clouds = [rng.normal(size=(int(rng.integers(30, 300)), 3)) * [0.03, 0.02, 0.01] for _ in range(12)]
    for order in (2, 3, 4):
        period = 2 * np.pi / order
        for p in clouds:
            want = symmetric_yaw(p, order)
            xy = torch.as_tensor(p[:, :2] - p[:, :2].mean(0))[None]
            got = float(ops.symmetric_yaw(xy, order)[0])
            assert abs((got - want + period / 2) % period - period / 2) < 1e-9
    for yaw in np.linspace(-0.7, 0.7, 8):  # a block's outline: the edges at yaw (mod 90 deg)
        pts = box_points((0.1, -0.05, 0.02), (0.06, 0.06, 0.04), yaw=yaw).astype(np.float64)
        edges = ((yaw + np.pi / 4) % (np.pi / 2)) - np.pi / 4
        assert footprint_yaw(pts) == pytest.approx(edges, abs=1e-6)
        corner = symmetric_yaw(pts, 4, centre="box", weight="r^order")
        assert (corner - edges) % (np.pi / 2) == pytest.approx(np.pi / 4, abs=1e-6)
