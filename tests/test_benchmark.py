"""Benchmark bookkeeping without the simulator: success aggregation and Points2Plans' strict packing rule."""

import numpy as np
import pytest

from spot_maniskill.benchmark import aggregate, ci95
from spot_maniskill.cloud import SegmentedCloud
from spot_maniskill.execution.executor import StepResult
from spot_maniskill.planners.plan import Plan, PlanStep, SearchStats
from spot_maniskill.scene import Scene
from spot_maniskill.tasks.constrained_packing.strict_rule import (
    blocked_placements,
    executed_transitions,
    judge_episode,
    plan_transitions,
)

BOARD = 0.12


def _block(x, y, z0, n=50, s=0.05):
    rng = np.random.default_rng(int(1000 * (x + 2 * y + 3 * z0)) % 2**31)
    return rng.uniform([x - s / 2, y - s / 2, z0], [x + s / 2, y + s / 2, z0 + s], size=(n, 3))


def _packing_plan(order):
    """Two blocks start on the table; ``order`` lists (object, (x, y)) shelf placements in plan order."""
    start = {0: (-0.3, 0.2), 1: (-0.3, -0.2)}
    pts = np.concatenate([_block(*start[i], 0.0) for i in (0, 1)])
    ids = np.repeat([0, 1], 50)
    cloud = SegmentedCloud(pts, ids, {0: "block_a", 1: "block_b"})
    predicted, cur, steps = [], pts.copy(), []
    for oid, (x, y) in order:
        cur = cur.copy()
        cur[ids == oid] = _block(x, y, BOARD)
        predicted.append(cur)
        steps.append(PlanStep(oid, cloud.classes[oid], np.eye(4), {}))
    return Plan("SpotConstrainedPacking-v1", "spot", steps, SearchStats(found=True), cloud, predicted)


def test_strict_packing_rule_counts_placements_behind_an_already_placed_block():
    back_first = _packing_plan([(0, (0.03, 0.0)), (1, (-0.04, 0.0))])  # back row, then in front of it
    assert blocked_placements(plan_transitions(back_first), BOARD) == 0
    front_first = _packing_plan([(0, (-0.04, 0.0)), (1, (0.03, 0.0))])  # second placement reaches past
    assert blocked_placements(plan_transitions(front_first), BOARD) == 1
    side_by_side = _packing_plan([(0, (-0.04, 0.05)), (1, (0.03, -0.05))])  # behind, but no y overlap
    assert blocked_placements(plan_transitions(side_by_side), BOARD) == 0


def test_strict_packing_rule_judges_the_executed_steps_replans_included():
    """The first plan was fine (back row first); after a replan the executed order put a block behind."""
    planned = _packing_plan([(0, (0.03, 0.0)), (1, (-0.04, 0.0))])
    executed = _packing_plan([(0, (-0.04, 0.0)), (1, (0.03, 0.0))])
    steps = [
        StepResult(True, "ok", i, s.object_id, s.object_class, cloud=executed.cloud_after(i + 1))
        for i, s in enumerate(executed.steps)
    ]
    assert len(executed_transitions(planned.initial, steps)) == 2
    scene = Scene("SpotConstrainedPacking-v1", (), {"shelf_height": BOARD}, {})
    result = type("Result", (), {"steps": steps})()
    assert judge_episode(planned.initial, planned, None, scene) == {"strict": True, "blocked_placements": 0}
    assert judge_episode(planned.initial, planned, result, scene) == {
        "strict": False,
        "blocked_placements": 1,
    }


def test_aggregate_means_over_seeds_with_ci():
    rows = [
        {"planner": "spot", "seed": s, "found": True, "exec_closed": s != 0, "plan_length_optimal": 2,
         "planning_s": 1.0, "generated": 10, "expanded": 3, "path_length": 2}
        for s in range(4)
    ]  # fmt: skip
    agg = aggregate(rows, ["found", "exec_closed"])
    assert agg["by_planner"]["spot"]["found"]["mean"] == 1.0
    assert agg["by_planner"]["spot"]["exec_closed"]["mean"] == pytest.approx(0.75)
    assert agg["by_planner"]["spot"]["exec_closed"]["ci95"] == pytest.approx(ci95([0, 1, 1, 1])[1])
    assert agg["by_length"]["spot"]["2"]["n"] == 4


def test_wta_floor_k_medians_matches_the_hexagonal_bound_and_finds_point_masses():
    """The WTA@10 floor's solver: 10 points on a uniform unit square cost ~0.12 (hexagonal-cell asymptotics
    0.377 / sqrt(10) = 0.119), well under 10 random points; two point masses cost ~0."""
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "wta_floor.py"
    spec = importlib.util.spec_from_file_location("wta_floor", path)
    floor = importlib.util.module_from_spec(spec)
    sys.modules["wta_floor"] = floor  # its dataclasses resolve their module
    spec.loader.exec_module(floor)
    rng = np.random.default_rng(0)
    cost = floor.unit_square_check(rng, 4000, 3)
    x = rng.random((4000, 2))
    w = np.full(len(x), 1 / len(x))
    assert 0.11 < cost < 0.135 < floor.expected_min(x, w, rng.random((10, 2)))
    masses = np.repeat([[0.0, 0.0], [1.0, 1.0]], 500, axis=0) + rng.normal(0, 1e-4, (1000, 2))
    wm = np.full(len(masses), 1e-3)
    c = floor.solve(rng, masses, wm, [floor.kmeanspp(rng, masses, wm, floor.K)])
    assert floor.expected_min(masses, wm, c) < 1e-3


@pytest.mark.parametrize(
    "argv, reset_seed, plan_seed",
    [
        (["--seed", "5"], 5, 5),
        (["--seed", "5", "--scene", "SCENE"], 5, 5),  # --seed seeds a scene's reset too, as in `run`
        (["--seed", "5", "--plan-seed", "7"], 5, 7),
        ([], 0, 0),
    ],
)
def test_plan_seed_means_what_it_means_in_run(monkeypatch, tmp_path, argv, reset_seed, plan_seed):
    """`plan --seed N` seeds the env reset and the planner (as `run --seed N` does); --plan-seed overrides."""
    from spot_maniskill import plan as plan_cli
    from spot_maniskill.suites import SCENES_DIR

    seen = {}

    class Env:
        def reset(self, seed=None, options=None):
            seen["reset"] = seed
            return None, {}

        def close(self):
            pass

    class Planner:
        def plan(self, cloud, rng):
            seen["draw"] = rng.random()
            return Plan("SpotBlockStacking-v1", "spot", [], SearchStats(found=True), cloud, [])

    monkeypatch.setattr(plan_cli, "make_env", lambda env_id: Env())
    monkeypatch.setattr(plan_cli, "observe", lambda env, obs: None)
    monkeypatch.setattr(plan_cli, "require_visible", lambda env, cloud: None)
    monkeypatch.setattr(plan_cli, "planner_from_args", lambda *a, **k: Planner())
    monkeypatch.setattr(plan_cli, "save_cloud_picture", lambda *a, **k: None)
    monkeypatch.setattr(plan_cli, "write_plan_outputs", lambda plan, out: {})
    monkeypatch.setattr(Plan, "describe", lambda self: "")
    argv = [str(SCENES_DIR / "block_stacking/len2/000.json") if a == "SCENE" else a for a in argv]
    assert plan_cli.main(["--env", "SpotBlockStacking", *argv, "--out", str(tmp_path)]) == 0
    assert seen["reset"] == reset_seed
    assert seen["draw"] == np.random.default_rng(plan_seed).random()


def test_horizon_scaling_groups_rows_by_planner_blocks_and_plan_length(tmp_path):
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "horizon_scaling.py"
    spec = importlib.util.spec_from_file_location("horizon_scaling", path)
    scaling = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(scaling)
    scenes = {}
    for n in (4, 6):
        f = tmp_path / f"n{n}.json"
        f.write_text(json.dumps({"objects": [{}] * n}))
        scenes[n] = str(f)
    rows = [
        {
            "scene": scenes[6],
            "planner": "spot",
            "plan_length_optimal": 8,
            "found": True,
            "planning_s": s,
            "generated": 100,
            "expanded": 10,
            "path_length": 8,
            "exec_closed": ok,
        }
        for s, ok in ((2.0, True), (4.0, False))
    ]
    rows.append(
        {
            "scene": scenes[6],
            "planner": "spot",
            "plan_length_optimal": 8,
            "found": False,
            "planning_s": 50.0,
            "generated": 900,
            "expanded": 200,
            "path_length": None,
        }
    )
    rows.append(
        {
            "scene": scenes[4],
            "planner": "beam",
            "plan_length_optimal": 2,
            "found": True,
            "planning_s": 0.5,
            "generated": 20,
            "expanded": 2,
            "path_length": 2,
        }
    )
    rows.append({"scene": scenes[4], "planner": "beam", "error": "boom"})  # an error row is not a result
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "rows.jsonl").write_text("\n".join(json.dumps(r) for r in rows))
    scaling.main(["--results", str(tmp_path / "run"), "--out", str(tmp_path / "out")])
    beam, spot = json.loads((tmp_path / "out" / "results.json").read_text())["entries"]
    assert (beam["planner"], beam["n_objects"], beam["plan_length"], beam["scenes"]) == ("beam", 4, 2, 1)
    assert (spot["n_objects"], spot["scenes"], spot["found"]) == (6, 3, 2)
    assert (
        spot["planning_s_median"] == 3.0 and spot["expanded_mean"] == 220 / 3
    )  # the failure counts in nodes
    assert (spot["closed_loop"], spot["executed"]) == (1, 2) and (tmp_path / "out" / "scaling.png").is_file()


def test_step_outcome_says_where_the_moved_object_ended_up():
    from spot_maniskill.benchmark import step_outcome
    from spot_maniskill.execution.executor import StepResult

    c = float(np.cos(np.pi / 4))  # object 1 lies on its side: 90 degrees about x
    step = StepResult(False, "unreachable", 3, 1, "cup", phase="plan", candidates_tried=3)
    step.grasp = {"failed_segments": ["approach", "approach", "lift"]}
    out = step_outcome(step, [0.115, 0.0, 0.02, c, c, 0, 0])
    assert out["object"] == "cup#1" and out["reason"] == "unreachable"
    assert out["tilt_deg"] == pytest.approx(90.0, abs=0.1)
    assert out["base_distance_m"] == pytest.approx(0.73)  # the robot's base is at x = -0.615
    assert out["failed_segments"] == {"approach": 2, "lift": 1}
    assert out["placement_error_m"] is None
