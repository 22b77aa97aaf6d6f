"""Plan round trip, words and pictures."""

from __future__ import annotations

import json

import numpy as np
from planner_synthetic import FixedSpotsSuggester, scene_of_length

from spot_maniskill.pipeline import build_planner
from spot_maniskill.planners.interfaces import UniformObjectSuggester, ZeroDeviation
from spot_maniskill.planners.plan import Plan
from spot_maniskill.planners.visualize import plan_graph_dot, plot_plan_strip, render_graph, search_graph_dot


def _plan(length=3, **kw):
    p = build_planner(
        "SpotBlockStacking-v1",
        planner="spot",
        placement=FixedSpotsSuggester(),
        object_suggester=UniformObjectSuggester(),
        deviation=ZeroDeviation(),
        **kw,
    )
    return p.plan(scene_of_length(length))


def test_plan_json_round_trip(tmp_path):
    plan = _plan()
    path = plan.to_json(tmp_path / "plan.json")
    d = json.loads(path.read_text())
    assert d["found"] and len(d["steps"]) == 3 and d["clouds"] == "plan.npz"
    assert path.stat().st_size < 20_000  # clouds live in the npz, not the JSON
    back = Plan.from_json(path)
    assert back.found and len(back) == 3 and back.stats.expanded == plan.stats.expanded
    for a, b in zip(plan.steps, back.steps, strict=True):
        assert a.object_id == b.object_id and a.object_class == b.object_class
        np.testing.assert_allclose(a.transform, b.transform)
        assert a.costs == b.costs
    np.testing.assert_allclose(back.cloud_after(3).points, plan.cloud_after(3).points)
    assert back.describe() == plan.describe()


def test_no_plan_round_trip(tmp_path):
    plan = _plan(4, max_expansions=3)
    assert not plan.found
    back = Plan.from_json(plan.to_json(tmp_path / "none.json"))
    assert not back.found and back.stats.reason == "budget" and back.steps == []


def test_describe_in_words():
    text = _plan(3).describe().splitlines()
    assert text[0].startswith("step 1: move red_block#0 onto the table")
    assert text[1] == "step 2: move green_block#1 onto blue_block#2"
    assert text[2] == "step 3: move red_block#0 onto green_block#1"


def test_graphs_and_strip(tmp_path):
    plan = _plan(2)
    dot = search_graph_dot(plan)
    assert dot.startswith("digraph") and dot.count("color=red") == 2  # the two plan edges
    assert plan_graph_dot(plan).count("->") == 2
    out = render_graph(plan, tmp_path / "search.png", engine=None)  # matplotlib fallback, no graphviz needed
    assert out.exists() and out.stat().st_size > 1000 and (tmp_path / "search.dot").exists()
    strip = plot_plan_strip(plan, tmp_path / "strip.png")
    assert strip.exists() and strip.stat().st_size > 1000


def test_describe_names_the_dish_an_object_nests_in():
    """A cup dropped inside a bowl has its foot below the bowl's rim: the bowl is still its host."""
    from spot_maniskill.cloud import TABLE_ID, SegmentedCloud
    from spot_maniskill.planners.plan import PlanStep, SearchStats

    def ring(centre, radius, z0, z1, n=200):
        a = np.linspace(0, 2 * np.pi, n)
        z = np.linspace(z0, z1, n)
        return np.c_[centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a), z]

    table = np.c_[np.random.default_rng(0).uniform(-0.4, 0.4, (300, 2)), np.zeros(300)]
    bowl, cup = ring((0.0, 0.0), 0.07, 0.0, 0.065), ring((0.25, 0.0), 0.035, 0.0, 0.085)
    points = np.concatenate([table, bowl, cup])
    ids = np.r_[np.full(300, TABLE_ID), np.zeros(200, int), np.ones(200, int)]
    initial = SegmentedCloud(points, ids, {TABLE_ID: "table", 0: "bowl", 1: "cup"})
    T = np.eye(4)
    T[:3, 3] = [-0.25, 0.0, 0.012]  # into the bowl, resting on its floor
    after = initial.transform_object(1, T).points
    plan = Plan("t", "spot", [PlanStep(1, "cup", T)], SearchStats(found=True), initial, [after])
    assert plan.describe_step(0) == "move cup#1 onto bowl#0"
