"""The table-bussing failure classifier (`benchmarks/bussing_failures.py`) on synthetic clouds: towers are
read from boxes, and a search whose placement model never proposes the needed move is classified so."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from planner_synthetic import FixedSpotsSuggester, make_cloud, tableware

from spot_maniskill.pipeline import build_planner
from spot_maniskill.planners.interfaces import UniformObjectSuggester, ZeroDeviation
from spot_maniskill.tasks.table_bussing.samplers import plan_lengths

BUSSING = "SpotTableBussing-v1"
_path = Path(__file__).resolve().parents[1] / "benchmarks" / "bussing_failures.py"
_spec = importlib.util.spec_from_file_location("bussing_failures", _path)
failures = importlib.util.module_from_spec(_spec)
sys.modules["bussing_failures"] = failures
_spec.loader.exec_module(failures)


def _scene():
    """Plate 0 (the reference) with cup 1 on it; plate 2 and bowl 3 on the table: the cup must come off
    before plate 2 can go on plate 0, then the bowl, then the cup (4 moves)."""
    cloud = make_cloud(
        [
            ("plate", tableware("plate", 0.0, 0.0)),
            ("cup", tableware("cup", 0.0, 0.0, z0=0.02)),
            ("plate", tableware("plate", 0.25, 0.2)),
            ("bowl", tableware("bowl", -0.2, 0.2)),
        ]
    )
    return cloud, frozenset({(0, 1), (2,), (3,)})


def _planner(placement, **kw):
    return build_planner(
        BUSSING,
        {"reference": 0},
        "spot",
        placement,
        UniformObjectSuggester(),
        ZeroDeviation(),
        disabled_priors=("centred_support", "class_rules", "top_down", "support_snap"),
        **kw,
    )


def test_towers_are_read_from_the_boxes_and_moves_recovered():
    cloud, towers = _scene()
    search = _planner(FixedSpotsSuggester()).search(cloud)
    pb = search.problem
    assert failures.symbolic_state(search.root.boxes, pb.radius0, pb.ids) == towers
    after = frozenset({(0,), (1,), (2,), (3,)})
    assert failures.move_between(towers, after) == (1, None)  # the cup onto the table
    assert failures.move_between(after, frozenset({(0, 2), (1,), (3,)})) == (2, 0)


def test_a_move_the_placement_model_never_proposes_is_classified_never_proposed():
    cloud, towers = _scene()
    classes = ("plate", "cup", "plate", "bowl")
    dist = plan_lengths(classes, 0)
    assert dist[towers] == 4
    # only free table spots: the plates never go onto each other
    spots = ((0.3, -0.3), (-0.3, -0.3), (0.0, 0.45))
    search = _planner(FixedSpotsSuggester(spots, stack=False), max_expansions=30).search(cloud)
    search.state.trace = []
    plan = search.run()
    assert not plan.found and search.state.trace
    out = failures.classify(
        search, SimpleNamespace(meta={"towers": [list(t) for t in towers]}), dist, classes
    )
    assert out["class"] == "never_proposed", out
    assert out["remaining"] <= 3 and all(host is not None for _, host in out["needed"])
    record = search.state.trace[0]
    assert {"node", "object", "host", "passes", "p"} <= set(record) and np.all(record["host"] == -1)
