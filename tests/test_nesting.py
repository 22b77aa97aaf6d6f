"""Dishes nest: drop-to-contact on the visible points, the oracle's nesting and accept rule, and the dense
head's context stages (wide EdgeConv, per-object pooling) with configs saved without them loading with them off."""

import numpy as np
import pytest
import torch

from spot_maniskill import se3
from spot_maniskill.cloud import TABLE_ID, SegmentedCloud
from spot_maniskill.learning.dense_head import DenseHead, DenseHeadConfig, _segment_max
from spot_maniskill.learning.placement import PlacementBatch
from spot_maniskill.planners.oracles import GeometricPlacementOracle, OracleConfig
from spot_maniskill.planners.synthetic import table_points
from spot_maniskill.shapes import drop_to_contact, revolved_rest_shift
from spot_maniskill.tasks.table_bussing.tableware import BOWL, CUP, PLATE, rest_offset, surface_points


def bowl_points(x: float, y: float, radius: float = 0.07, n: int = 60) -> np.ndarray:
    """Inner surface z = 0.01 + 4 r^2 of a bowl standing on the table at (x, y), plus its rim ring."""
    r, a = np.meshgrid(np.linspace(0, radius, n // 2), np.linspace(0, 2 * np.pi, n, endpoint=False))
    inner = np.stack([x + r * np.cos(a), y + r * np.sin(a), 0.01 + 4 * r**2], -1).reshape(-1, 3)
    wall_z = np.linspace(0.0, 0.01 + 4 * radius**2, 8)
    ring = [[x + radius * np.cos(t), y + radius * np.sin(t), z] for t in a[:, 0] for z in wall_z]
    return np.concatenate([inner, np.array(ring)])


def cup_points(x: float, y: float, z0: float, radius: float = 0.03, height: float = 0.08) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    wall = [
        [x + radius * np.cos(t), y + radius * np.sin(t), z0 + h]
        for t in a
        for h in np.linspace(0, height, 12)
    ]
    r, b = np.meshgrid(np.linspace(0, radius, 6), a)
    floor = np.stack([x + r * np.cos(b), y + r * np.sin(b), np.full_like(r, z0 + 0.005)], -1).reshape(-1, 3)
    return np.concatenate([np.array(wall), floor])


def test_drop_to_contact_nests_a_cup_in_a_bowl_and_rests_a_box_on_the_table():
    bowl = bowl_points(0.0, 0.0)
    cup = cup_points(0.0, 0.0, z0=0.2)
    dz = drop_to_contact(cup, bowl, gap=0.0)
    # the cup's foot ring (r = 3 cm) meets the inner wall at 0.01 + 4 * 0.03^2 = 13.6 mm
    assert dz is not None and 0.2 + dz == pytest.approx(0.0136, abs=2e-3)
    assert 0.2 + dz < bowl[:, 2].max() - 0.01  # well below the rim: nested, not resting on the bbox top
    table = table_points(0.0, half=0.3, spacing=0.004)
    box = cup_points(0.2, 0.2, z0=0.1)
    assert 0.1 + drop_to_contact(box, table, gap=0.002) == pytest.approx(0.002, abs=1e-6)
    assert drop_to_contact(box, bowl) is None  # nothing under its footprint


def seen_dish(spec, xy, foot_z: float, seed: int) -> np.ndarray:
    """Surface points of an upright dish's half facing +x (what one side of the cameras sees)."""
    pts = surface_points(spec, [xy[0], xy[1], foot_z], n=3000, seed=seed)
    return pts[pts[:, 0] > xy[0] - 0.2 * spec.outer_radius]


@pytest.mark.parametrize(
    "upper, lower", [(CUP, CUP), (CUP, BOWL), (BOWL, BOWL), (PLATE, BOWL), (PLATE, PLATE)]
)
def test_revolved_rest_shift_rests_a_dish_where_the_tableware_geometry_does(upper, lower):
    """A cup's flare is steep (5:1): the drop on neighbouring points stops it on the lower cup's rim, 3 cm
    above the nest; the swept solid meets the rim where the flare is as wide as the lip."""
    axis = np.array([0.1, -0.05])
    support = seen_dish(lower, axis, 0.0, seed=1)
    moved = seen_dish(upper, axis, 0.3, seed=2)  # held 30 cm up, on the lower dish's axis
    truth = rest_offset(upper, lower)
    dz = revolved_rest_shift(moved, support, axis, gap=0.0)
    # truth is for the collision hulls, whose wedge chords reach 0.7 mm inside the sampled smooth surface
    assert dz is not None and -0.004 < (0.3 + dz) - truth < 0.004
    if (upper, lower) == (CUP, CUP):
        assert 0.3 + drop_to_contact(moved, support, gap=0.0) - truth > 0.02
    assert revolved_rest_shift(moved, support + [0.5, 0.0, 0.0], axis) is None  # nothing under it


def bussing_cloud() -> SegmentedCloud:
    bowl = bowl_points(0.0, 0.0)
    cup = cup_points(0.15, 0.1, z0=0.0)
    table = table_points(0.0, half=0.3, spacing=0.01)
    pts = np.concatenate([bowl, cup, table])
    ids = np.concatenate([np.zeros(len(bowl)), np.ones(len(cup)), np.full(len(table), TABLE_ID)]).astype(int)
    return SegmentedCloud(pts, ids, {0: "bowl", 1: "cup", TABLE_ID: "table"})


def _stack_bottoms(cloud, config, oid):
    ((Ts, _),) = GeometricPlacementOracle(config).suggest(cloud, [oid], 10, np.random.default_rng(0))
    host = cloud.object_points(1 - oid)
    out = []
    for T in Ts:
        placed = se3.apply(T, cloud.object_points(oid))
        if np.linalg.norm(placed[:, :2].mean(0) - host[:, :2].mean(0)) < 0.01:
            out.append(float(placed[:, 2].min()))
    return out


def test_oracle_nests_dishes_and_respects_the_accept_rule():
    cloud = bussing_cloud()
    rim = cloud.object_points(0)[:, 2].max()
    nested = _stack_bottoms(cloud, OracleConfig(), oid=1)
    flat = _stack_bottoms(cloud, OracleConfig(nest=False), oid=1)
    assert len(nested) == 1 and len(flat) == 1
    assert flat[0] == pytest.approx(rim, abs=1e-6)  # bbox rule: on the rim's height
    assert nested[0] < rim - 0.01  # drop to contact: inside the bowl
    # a cup accepts nothing: the bowl is never proposed onto it when the task's rule is given
    assert len(_stack_bottoms(cloud, OracleConfig(), oid=0)) == 1
    assert _stack_bottoms(cloud, OracleConfig(accepts=frozenset({("bowl", "cup")})), oid=0) == []


def test_segment_max_pools_each_segment():
    f = torch.tensor([[[1.0], [5.0], [2.0], [-1.0]], [[0.0], [3.0], [4.0], [7.0]]])
    ids = torch.tensor([[0, 0, -1, -1], [2, 2, 2, -1]])
    out = _segment_max(f, ids)
    assert out[0, :, 0].tolist() == [5.0, 5.0, 2.0, 2.0]
    assert out[1, :, 0].tolist() == [4.0, 4.0, 4.0, 7.0]


def test_dense_head_context_stages_are_used_and_legacy_configs_load_without_them():
    legacy = DenseHeadConfig(context_k=0, object_pool=False).to_dict()
    del legacy["context_k"], legacy["object_pool"]
    old = DenseHeadConfig.from_dict(legacy)
    assert old.context_k == 0 and not old.object_pool
    assert not hasattr(DenseHead(old), "context_f") and not hasattr(DenseHead(old), "pool")
    new = DenseHeadConfig.from_dict(DenseHeadConfig().to_dict())
    assert new.context_k > 0 and new.object_pool
    # both stages run on a batch and keep the head's output shapes
    torch.manual_seed(0)
    head = DenseHead(DenseHeadConfig(n_action=16, n_anchor=64, context_k=12)).eval()
    g = torch.Generator().manual_seed(0)
    ids = torch.tensor([[0] * 20 + [1] * 20 + [-1] * 24])
    batch = PlacementBatch(
        torch.rand(1, 16, 3, generator=g),
        torch.rand(1, 64, 3, generator=g),
        ids >= 0,
        torch.eye(4)[None],
        torch.tensor([4]),
        anchor_ids=ids,
    )
    logits, off, yaw = head(batch)
    assert logits.shape == (1, 64) and off.shape == (1, 64, 3) and yaw.shape == (1, 64, head.cfg.yaw_bins)
    assert torch.isfinite(logits).all()


def test_a_bowl_nested_in_the_reference_plate_counts_as_on_it():
    from spot_maniskill.tasks.table_bussing.goal import TableBussingGoal

    plate = table_points(0.005, half=0.11, spacing=0.01)  # the plate's rim edge is its lowest visible point
    plate = np.concatenate([plate, plate + [0, 0, 0.026]])
    bowl = bowl_points(0.0, 0.0) + [0, 0, 0.007]  # foot hidden inside the plate: 2 mm above its edge
    table = table_points(0.0, half=0.3, spacing=0.02)
    table = table[np.linalg.norm(table[:, :2], axis=1) > 0.12]
    pts = np.concatenate([plate, bowl, table])
    ids = np.concatenate([np.zeros(len(plate)), np.ones(len(bowl)), np.full(len(table), TABLE_ID)]).astype(
        int
    )
    cloud = SegmentedCloud(pts, ids, {0: "plate", 1: "bowl", TABLE_ID: "table"})
    assert TableBussingGoal(reference_id=0).goal(cloud)
    assert not TableBussingGoal(reference_id=0, min_rise=0.003).goal(cloud)  # a 3 mm minimum rise rejects it


def test_oracle_tops_only_skips_a_bowl_holding_a_cup():
    bowl, cup = bowl_points(0.0, 0.0), cup_points(0.0, 0.0, z0=0.014)
    plate = table_points(0.0, half=0.1, spacing=0.01) + [0.25, 0.1, 0.01]
    table = table_points(0.0, half=0.4, spacing=0.02)
    pts = np.concatenate([bowl, cup, plate, table])
    ids = np.repeat([0, 1, 2, TABLE_ID], [len(bowl), len(cup), len(plate), len(table)])
    cloud = SegmentedCloud(pts, ids, {0: "bowl", 1: "cup", 2: "plate", TABLE_ID: "table"})
    accepts = frozenset({("bowl", "plate"), ("cup", "plate")})

    def hosts(config):
        ((Ts, _),) = GeometricPlacementOracle(config).suggest(cloud, [2], 10, np.random.default_rng(0))
        xy = [se3.apply(T, cloud.object_points(2)).mean(0)[:2] for T in Ts]
        return sum(np.linalg.norm(c) < 0.01 for c in xy)

    assert hosts(OracleConfig(accepts=accepts)) == 2  # onto the bowl and onto the cup in it
    assert hosts(OracleConfig(accepts=accepts, tops_only=True)) == 1  # only the cup is a tower top


def test_closed_loop_deviation_ignores_occlusion_but_not_motion():
    from spot_maniskill.execution.closed_loop import object_deviations

    bowl = bowl_points(0.0, 0.0)
    table = table_points(0.0, half=0.3, spacing=0.02)
    pred = SegmentedCloud(
        np.concatenate([bowl, table]),
        np.repeat([0, TABLE_ID], [len(bowl), len(table)]),
        {0: "bowl", TABLE_ID: "table"},
    )
    hidden = np.linalg.norm(bowl[:, :2], axis=1) < 0.04  # a cup put in the bowl hides its floor
    seen = SegmentedCloud(
        np.concatenate([bowl[~hidden], table]),
        np.repeat([0, TABLE_ID], [int((~hidden).sum()), len(table)]),
        pred.classes,
    )
    moved = SegmentedCloud(
        seen.points + (seen.object_ids == 0)[:, None] * [0.03, 0.0, 0.0], seen.object_ids, pred.classes
    )
    assert object_deviations(seen, pred)[0] < 1e-4
    assert object_deviations(pred, seen)[0] < 1e-4  # revealed again when the cup is taken out
    assert object_deviations(moved, pred)[0] > 0.01


def test_revolved_objects_get_axis_aligned_boxes():
    from spot_maniskill.shapes import object_boxes

    a = np.linspace(np.pi / 8, np.pi, 120)  # a partial rim ring, as the cameras see a plate
    ring = np.column_stack([0.11 * np.cos(a), 0.11 * np.sin(a), np.full(120, 0.03)])
    ring = np.concatenate([ring, ring * [1, 1, 0]])
    box = lambda cls: object_boxes(SegmentedCloud(ring, np.zeros(len(ring), int), {0: cls}), [0])[0]  # noqa: E731
    # the square around the rim circle: the whole plate, not the seen half (its box would be off 5.5 cm)
    np.testing.assert_allclose(box("plate")[:, :2], [[-0.11, -0.11], [0.11, 0.11]], atol=1e-6)
    assert np.ptp(box("crate")[:, :2], axis=0).max() > np.ptp(ring[:, :2], axis=0).max() + 0.01  # yawed box


def test_rim_circle_needs_points_on_a_circle_else_dishes_keep_their_point_box():
    from spot_maniskill.shapes import oriented_box, rim_circle

    rng = np.random.default_rng(0)
    a = rng.uniform(-np.pi / 2, np.pi / 2, 300)  # the half of a bowl rim a low camera sees
    z = rng.uniform(0.0, 0.065, 300)
    r = 0.045 + (0.075 - 0.045) * z / 0.065
    bowl = np.column_stack([0.2 + r * np.cos(a), -0.1 + r * np.sin(a), z])
    centre, radius = rim_circle(bowl)
    np.testing.assert_allclose(centre, [0.2, -0.1], atol=2e-3)
    assert abs(radius - 0.073) < 3e-3
    # a cup lying on its side: its top band is a line along the cup, not a circle
    t, phi = rng.uniform(0, 0.085, 400), rng.uniform(0, np.pi, 400)
    fallen = np.column_stack([t, 0.038 * np.cos(phi), 0.038 + 0.038 * np.sin(phi)])
    assert rim_circle(fallen) is None
    box = oriented_box(fallen, revolved=True)
    np.testing.assert_allclose(box.centre, 0.5 * (fallen.min(0) + fallen.max(0)), atol=1e-9)


def test_closed_loop_remembers_an_object_hidden_under_a_lid():
    from spot_maniskill.execution.closed_loop import object_deviations, remember_occluded

    pred = bussing_cloud()  # bowl 0, cup 1, table
    seen = pred.select(pred.object_ids != 0)  # a plate laid on the bowl hides it completely
    assert 0 in seen.missing_objects()
    filled, ids = remember_occluded(seen, pred)
    assert ids == [0] and not filled.missing_objects()
    np.testing.assert_array_equal(filled.object_points(0), pred.object_points(0))
    assert max(object_deviations(filled, pred).values()) < 1e-4
    assert remember_occluded(pred, pred) == (pred, [])


def test_a_grasp_that_closed_on_nothing_is_retried_towards_the_same_target():
    from spot_maniskill.execution.executor import ExecutorConfig, StepExecutor, StepResult

    cloud = bussing_cloud()
    nudged = cloud.transform_object(
        1, se3.make_transform(np.eye(3), [0.01, 0.0, 0.0])
    )  # the fingers pushed the cup
    calls = []

    def attempt(self, c, oid, T, k):
        calls.append((c, T))
        yield np.zeros(8)
        ok = len(calls) > 1
        return StepResult(ok, "ok" if ok else "not_grasped", k, oid, "cup", env_steps=5, cloud=nudged)

    ex = StepExecutor.__new__(StepExecutor)
    ex.config = ExecutorConfig()
    ex._attempt = attempt.__get__(ex)
    T = se3.make_transform(np.eye(3), [-0.15, -0.1, 0.0])
    gen = ex.step_actions(cloud, 1, T)
    actions = []
    try:
        while True:
            actions.append(next(gen))
    except StopIteration as stop:
        result = stop.value
    assert result.ok and result.retries == 1 and result.env_steps == 10 and len(actions) == 2
    (_, T1), (c2, T2) = calls
    target = se3.apply(T1, cloud.object_points(1)).mean(0)
    np.testing.assert_allclose(se3.apply(T2, c2.object_points(1)).mean(0), target, atol=1e-6)
