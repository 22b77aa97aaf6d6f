"""Planning benchmark: time and nodes by optimal plan length, per planner config.

    .venv/bin/python benchmarks/plan_suite.py --out out/plan_suite

Writes ``results.json`` (one row per scene and config) and ``results.md`` (a table by plan length).
The default suite is **synthetic** block-stacking clouds (`planners.synthetic.scene_of_length`) planned
with the **GeometricPlacementOracle** (a hand-made geometric upper-bound baseline, not the learned
TAXPose-D suggester), uniform object probabilities and no MDE; the output says so. A suite of rendered
scenes plugs in through ``run_suite(scenes=...)``: any iterable of (cloud, optimal_length) pairs.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import statistics
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from spot_maniskill.cloud import SegmentedCloud
from spot_maniskill.planners.collision import CollisionConfig, VoxelCollision
from spot_maniskill.planners.configs import make_planner
from spot_maniskill.planners.interfaces import UniformObjectSuggester, ZeroDeviation
from spot_maniskill.planners.oracles import GeometricPlacementOracle
from spot_maniskill.planners.search import Planner
from spot_maniskill.planners.synthetic import scene_of_length

PICK_MAX, DROP_MAX = 0.17, 0.10
ORACLE_LABEL = (
    "synthetic block-stacking clouds; placement = GeometricPlacementOracle (geometric upper-bound "
    "baseline, NOT the learned suggester); object suggester = uniform; deviation = 0"
)


def synthetic_block_suite(
    per_length: int = 10, lengths=(1, 2, 3, 4), seed: int = 0
) -> Iterator[tuple[SegmentedCloud, int]]:
    """(cloud, optimal length) pairs: random xy/yaw layouts of the fixed-length scene types."""
    rng = np.random.default_rng(seed)
    for length in lengths:
        for _ in range(per_length):
            yield scene_of_length(length, rng), length


def oracle_planner_factory(
    env_id: str = "SpotBlockStacking-v1", **overrides: Any
) -> Callable[[str], Planner]:
    def make(config: str) -> Planner:
        return make_planner(
            config, env_id, GeometricPlacementOracle(), UniformObjectSuggester(), ZeroDeviation(), **overrides
        )

    return make


def run_suite(
    scenes: Iterable[tuple[SegmentedCloud, int]],
    make: Callable[[str], Planner],
    configs: list[str],
    label: str,
) -> dict[str, Any]:
    scenes = list(scenes)
    checker = VoxelCollision()
    rows = []
    for name in configs:
        planner = make(name)
        for i, (cloud, optimal) in enumerate(scenes):
            plan = planner.plan(cloud)
            s = plan.stats
            goal_ok = bool(plan.found and planner.task.goal(plan.cloud_after(len(plan.steps))))
            # recomputed with SPOT's collision semantics (lift 0, whatever the config used), against the
            # pruning thresholds of SPOT's original code (which it leaves unused) pick < 0.17, drop < 0.10 at every step
            ratios = [
                checker.action_ratios(plan.cloud_after(i), st.object_id, st.transform)
                for i, st in enumerate(plan.steps)
            ]
            feasible = plan.found and all(pk < PICK_MAX and dr < DROP_MAX for pk, dr in ratios)
            rows.append(
                {
                    "config": name,
                    "scene": i,
                    "optimal_length": optimal,
                    "found": plan.found,
                    "goal_verified": goal_ok,
                    "collision_free": bool(feasible),
                    "path_length": s.path_length,
                    "time_s": s.planning_time,
                    "expanded": s.expanded,
                    "generated": s.generated,
                    "duplicates_pruned": s.duplicates_pruned,
                    "timing": s.timing,
                }
            )
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    machine = f"{platform.machine()}, {os.cpu_count()} CPUs, CPU only; load average at the end {load}"
    return {"label": label, "machine": machine, "rows": rows}


def _med(xs: list[float]) -> float:
    return statistics.median(xs) if xs else float("nan")


def markdown(result: dict[str, Any]) -> str:
    rows = result["rows"]
    lines = [
        f"# Planning benchmark\n\n**Setup:** {result['label']}.\n\nMachine: {result['machine']}. "
        f"Collision-free = every step within SPOT's original thresholds pick < {PICK_MAX}, drop < {DROP_MAX}.\n",
        "| config | optimal length | scenes | found | optimal-length plans | collision-free plans "
        "| median time (s) | max time (s) | median generated | median expanded |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    configs = list(dict.fromkeys(r["config"] for r in rows))
    for c in configs:
        for L in sorted({r["optimal_length"] for r in rows}):
            sel = [r for r in rows if r["config"] == c and r["optimal_length"] == L]
            found = [r for r in sel if r["found"]]
            opt = [r for r in found if r["path_length"] == L]
            lines.append(
                f"| {c} | {L} | {len(sel)} | {len(found)} | {len(opt)} | {sum(r['collision_free'] for r in sel)} "
                f"| {_med([r['time_s'] for r in sel]):.3f} "
                f"| {max(r['time_s'] for r in sel):.3f} | {_med([r['generated'] for r in sel]):.0f} "
                f"| {_med([r['expanded'] for r in sel]):.0f} |"
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("out/plan_suite"))
    ap.add_argument(
        "--configs",
        default="spot,beam,greedy,random_rollouts,no_collision,no_probability,no_duplicate_detection",
    )
    ap.add_argument("--per-length", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--lift", type=float, default=0.0, help="collision lift in m (0 = SPOT's original semantics)"
    )
    ap.add_argument("--env", default="SpotBlockStacking-v1")
    ap.add_argument(
        "--scenes",
        default=None,
        help="module:function returning an iterable of (SegmentedCloud, optimal_length); default: synthetic blocks",
    )
    args = ap.parse_args()
    label = ORACLE_LABEL + (
        f"; collision lift {args.lift} m" if args.lift else "; SPOT's collision semantics"
    )
    make = oracle_planner_factory(args.env, collision=CollisionConfig(lift=args.lift))
    if args.scenes:
        module, func = args.scenes.split(":")
        scenes = getattr(importlib.import_module(module), func)()
        label = label.replace("synthetic block-stacking clouds", f"scenes from {args.scenes} ({args.env})")
    else:
        scenes = synthetic_block_suite(args.per_length, seed=args.seed)
    result = run_suite(scenes, make, args.configs.split(","), label)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(result, indent=1))
    md = markdown(result)
    (args.out / "results.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
