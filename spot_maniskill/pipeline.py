"""Glue shared by the command-line tools: build a planner for a scene, write a plan's outputs."""

from __future__ import annotations

import json
from pathlib import Path

from spot_maniskill.planners.configs import CONFIGS, make_planner
from spot_maniskill.planners.factories import default_checkpoint_dir, load_learned
from spot_maniskill.planners.heuristics import task_for_scene
from spot_maniskill.planners.interfaces import UniformObjectSuggester, ZeroDeviation
from spot_maniskill.planners.oracles import GeometricPlacementOracle, OracleConfig
from spot_maniskill.planners.plan import Plan
from spot_maniskill.planners.visualize import plot_plan_strip, render_graph
from spot_maniskill.scene import Scene
from spot_maniskill.tableware_rules import ACCEPTS

OBJECT_SUGGESTERS = ("learned", "uniform")
DEVIATIONS = ("learned", "teleport", "none")
PLACEMENTS = ("learned", "dense", "taxposed", "oracle")
"""``learned``: the task's shipped placement checkpoint (the dense head, which measured better than
TAXPose-D-lite: `benchmarks/results/model_metrics`); ``dense`` / ``taxposed``: that model's checkpoint
(``dense_head.pt`` / ``taxposed.pt``); ``oracle``: the geometric upper-bound baseline
(`GeometricPlacementOracle`), which reads the cloud only but hand-codes the task."""
PLACEMENT_FILES = {"dense": "dense_head", "taxposed": "taxposed"}
DEVIATION_FILES = {"teleport": "mde_teleport"}
"""``teleport``: table bussing's first MDE (session 1), trained on labels whose moves left a dish's load
behind, so it scores moving a loaded plate no higher than a free one. The default bussing MDE learns from
carried-load labels (`mde_demos --carry-load`); with centred support both planned and executed 48 / 48
bussing episodes closed loop (BENCHMARKS.md)."""


class UnknownPlannerError(ValueError):
    pass


def oracle_config(scene: Scene) -> OracleConfig:
    """The oracle baseline's config for the scene's task: for table bussing, which dish accepts which, tower
    tops only, and table spots over the env's whole spawn area (dish centres x in [-0.25, 0.15], y in
    [-0.25, 0.25]; the default +-0.2 m footprint region has no free spot for a 22 cm plate)."""
    if scene.env_id == "SpotTableBussing-v1":
        return OracleConfig(
            accepts=ACCEPTS,
            tops_only=True,
            workspace_min=(-0.36, -0.36),
            workspace_max=(0.26, 0.36),
        )
    return OracleConfig()


def build_planner(
    scene: Scene,
    planner: str = "spot",
    placement: str = "learned",
    object_suggester: str = "learned",
    deviation: str = "learned",
    checkpoint_dir=None,
    **overrides,
):
    """A planner for the scene's task and goal. Learned suggesters load from the shipped checkpoints;
    ``oracle`` / ``uniform`` / ``none`` substitute the baseline, the ablation, or no deviation cost."""
    import spot_maniskill.learning.suggesters  # noqa: F401  (registers the learned-model loaders)

    if planner not in CONFIGS:
        raise UnknownPlannerError(f"unknown planner {planner!r}; known: {', '.join(sorted(CONFIGS))}")
    for value, allowed, what in (
        (placement, PLACEMENTS, "placement suggester"),
        (object_suggester, OBJECT_SUGGESTERS, "object suggester"),
        (deviation, DEVIATIONS, "deviation estimator"),
    ):
        if value not in allowed:
            raise UnknownPlannerError(f"unknown {what} {value!r}; known: {', '.join(allowed)}")
    if placement == "oracle":
        suggester = GeometricPlacementOracle(oracle_config(scene))
    else:  # None: make_planner loads the default checkpoint
        suggester = _named_checkpoint("placement", PLACEMENT_FILES.get(placement), scene, checkpoint_dir)
    if deviation == "none":
        estimator = ZeroDeviation()
    else:
        estimator = _named_checkpoint("deviation", DEVIATION_FILES.get(deviation), scene, checkpoint_dir)
    return make_planner(
        planner,
        task_for_scene(scene),
        placement=suggester,
        object_suggester=UniformObjectSuggester() if object_suggester == "uniform" else None,
        deviation=estimator,
        checkpoint_dir=checkpoint_dir,
        **overrides,
    )


def _named_checkpoint(kind: str, stem: str | None, scene: Scene, checkpoint_dir):
    """The learned model in ``<checkpoint_dir>/<env>/<stem>.pt``; None (make_planner loads the default) when
    ``stem`` is None."""
    if stem is None:
        return None
    root = Path(checkpoint_dir) if checkpoint_dir is not None else default_checkpoint_dir()
    return load_learned(kind, scene.env_id, checkpoint=root / scene.env_id / f"{stem}.pt")


def write_plan_outputs(plan: Plan, out: Path, pictures: bool = True) -> dict[str, str]:
    """plan.json (+ clouds npz), stats.json, and pictures: search graph, plan graph, predicted-cloud strip."""
    out.mkdir(parents=True, exist_ok=True)
    files = {"plan": str(plan.to_json(out / "plan.json"))}
    (out / "stats.json").write_text(json.dumps(plan.to_dict()["stats"], indent=1))
    files["stats"] = str(out / "stats.json")
    if pictures:
        files["search_graph"] = str(render_graph(plan, out / "search_graph.png", which="search"))
        files["plan_graph"] = str(render_graph(plan, out / "plan_graph.png", which="plan"))
        if plan.found:
            files["plan_strip"] = str(plot_plan_strip(plan, out / "plan_strip.png"))
    return files
