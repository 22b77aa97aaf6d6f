"""Plate rim pinches against how a plate rests: one pick-and-place of the reference plate per scene, from
the table, a bowl, two nested bowls and another plate, over a grid of positions and yaws, for grasp
variants; whether the plate is held, how far it swings in the fingers and whether the dish under it moves.

    .venv/bin/python benchmarks/plate_pinch.py --variants default depth_6.5mm whole_rim_top \\
        --out benchmarks/results/plate_pinch

Each scene is the two-bowl (or two-plate) bussing set with the plate's tower at one of nine spots
(x 8-12 cm, y -13..13 cm, yaw stepped 35 deg) and the other dishes parked at the table's back corners; the
executor (table bussing's config) moves the plate, seen only in its segmented cloud, to a free spot at
x = -14 cm. Variants: ``default`` (the shipped `GraspConfig` and `MotionPlanner`), ``depth_<d>mm``
(``GraspConfig.rim_depth``), ``whole_rim_top`` (the pinch measured from the whole rim's top instead of
the lip where the fingers close, `grasps.rim_top_at`) and ``tolerance_<t>mm``
(``MotionPlanner.goal_tolerance``); joined with ``+``. Simulator poses are read for judging only: the
plate's tilt in the hand after the fingers close, and how far the dish it rested on moved.
Writes ``rows.jsonl`` (one row per variant and scene, resumable), ``results.json`` and ``results.md``.
"""

from __future__ import annotations

import argparse
import itertools
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from spot_maniskill.tasks.table_bussing.tableware import TABLEWARE

SUPPORTS = ("table", "bowl", "two_bowls", "plate")
SPOTS = [(x, y) for x in (0.08, 0.10, 0.12) for y in (-0.13, 0.0, 0.13)]
PARK = ((-0.21, 0.21), (-0.21, -0.21))
PLACE_XY = (-0.14, 0.0)
SWUNG_DEG = 15.0
"""A plate tilted further than this in the fingers counts as swung."""


def scene_dict(support: str, spot: int) -> dict:
    """The bussing scene with the reference plate (id 0) on ``support`` at ``SPOTS[spot]``."""
    x, y = SPOTS[spot]
    yaw0 = 0.2 + 0.61 * spot

    def quat(yaw: float) -> list[float]:
        return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]

    cup = ("cup", [*PARK[1], 0.0425])
    if support == "plate":
        objects = [("plate", [x, y, 0.039009]), ("plate", [x, y, 0.015]), ("bowl", [*PARK[0], 0.0325]), cup]
        variant = "two_plates"
    else:
        plate_z = {"table": 0.015, "bowl": 0.08, "two_bowls": 0.11446}[support]
        upper = {"table": [*PARK[0], 0.06646], "bowl": [*PARK[0], 0.0325], "two_bowls": [x, y, 0.06646]}[
            support
        ]
        lower = [*PARK[0], 0.0325] if support == "table" else [x, y, 0.0325]
        objects = [("plate", [x, y, plate_z]), ("bowl", upper), ("bowl", lower), cup]
        variant = "two_bowls"
    return {
        "format": "spot-maniskill-scene/1",
        "env_id": "SpotTableBussing-v1",
        "objects": [
            {"id": i, "class": c, "size": list(TABLEWARE[c].size), "pose": [*p, *quat(yaw0 + 0.7 * i)]}
            for i, (c, p) in enumerate(objects)
        ],
        "goal": {"type": "stack_on_reference", "reference": 0},
        "meta": {"variant": variant},
    }


def supporting_object(support: str) -> int | None:
    return {"table": None, "bowl": 2, "two_bowls": 1, "plate": 1}[support]


def parse_variant(name: str) -> dict:
    """``default``, ``depth_<d>mm``, ``whole_rim_top``, ``tolerance_<t>mm``, joined with ``+``."""
    out: dict = {}
    for part in name.split("+"):
        try:
            if part == "default":
                continue
            if part == "whole_rim_top":
                out["whole_rim_top"] = True
            elif part.startswith("depth_") and part.endswith("mm"):
                out["rim_depth"] = float(part[6:-2]) / 1000
            elif part.startswith("tolerance_") and part.endswith("mm"):
                out["goal_tolerance"] = float(part[10:-2]) / 1000
            else:
                raise ValueError
        except ValueError:
            raise ValueError(
                f"--variants: unknown variant {part!r} (default, depth_<d>mm, whole_rim_top, tolerance_<t>mm, "
                "joined with +)"
            ) from None
    return out


def run_one(env, variant: str, support: str, spot: int) -> dict:
    import spot_maniskill.execution.grasps as grasps
    from spot_maniskill import se3
    from spot_maniskill.execution.drive import drive
    from spot_maniskill.execution.executor import StepExecutor, executor_config_for
    from spot_maniskill.observation import observe
    from spot_maniskill.scene import Scene

    settings = parse_variant(variant)
    base = env.unwrapped
    scene = Scene.from_dict(scene_dict(support, spot), source=f"{support}/{spot}")
    obs, _ = env.reset(seed=0, options={"scene": scene, "reconfigure": True})
    cloud = observe(env, obs)
    config = executor_config_for(env)
    if "rim_depth" in settings:
        config = replace(config, grasp=replace(config.grasp, rim_depth=settings["rim_depth"]))
    executor = StepExecutor(env, config)
    if "goal_tolerance" in settings:
        executor.motion.goal_tolerance = settings["goal_tolerance"]
    points = cloud.object_points(0)
    T = np.eye(4)
    T[:3, 3] = [*(np.asarray(PLACE_XY) - 0.5 * (points.max(0) + points.min(0))[:2]), -points[:, 2].min()]

    def tilt_deg() -> float:
        R = se3.pose_to_matrix(base.objects[0].pose.raw_pose[0].cpu().numpy())
        return float(np.degrees(np.arccos(np.clip(R[2, 2], -1.0, 1.0))))

    under = supporting_object(support)
    under_start = None if under is None else base.objects[under].pose.raw_pose[0, :3].cpu().numpy().copy()
    tilt_start, track = tilt_deg(), {"closed": False, "swing": 0.0, "close_z": None}
    step = env.step

    def tracked_step(action):
        out = step(action)
        finger = float(base.agent.robot.get_qpos()[0, -1])
        if not track["closed"] and finger < 0.035 and track.get("opened"):
            track["closed"], track["close_z"] = True, float(base.agent.tcp.pose.raw_pose[0, 2])
        track["opened"] = track.get("opened") or finger > 0.039
        if track["closed"]:
            track["swing"] = max(track["swing"], tilt_deg() - tilt_start)
        return out

    original_top = grasps.rim_top_at
    if settings.get("whole_rim_top"):
        grasps.rim_top_at = lambda points, est, angle, config=None: est.top
    env.step = tracked_step
    try:
        result, _, _ = drive(env, executor.step_actions(cloud, 0, T))
    finally:
        env.step = step
        grasps.rim_top_at = original_top
    under_moved = (
        0.0
        if under is None
        else float(np.linalg.norm(base.objects[under].pose.raw_pose[0, :3].cpu().numpy() - under_start))
    )
    target_z = result.grasp.get("tcp") if isinstance(result.grasp, dict) else None
    return {
        "variant": variant,
        "support": support,
        "spot": spot,
        "ok": bool(result.ok),
        "reason": result.reason,
        "resting_tilt_deg": round(tilt_start, 2),
        "swing_deg": round(track["swing"], 2),
        "pinch_tcp_z_mm": None if target_z is None else round(1000 * target_z[2], 2),
        "closed_tcp_z_mm": None if track["close_z"] is None else round(1000 * track["close_z"], 2),
        "placement_error_mm": None
        if result.placement_error is None or not np.isfinite(result.placement_error)
        else round(1000 * result.placement_error, 2),
        "under_moved_mm": round(1000 * under_moved, 2),
    }


def summarize(rows: list[dict], variants: list[str]) -> dict:
    table = {}
    for v in variants:
        table[v] = {}
        for s in (*SUPPORTS, "all"):
            rs = [r for r in rows if r["variant"] == v and (s == "all" or r["support"] == s)]
            if rs:
                table[v][s] = {
                    "n": len(rs),
                    "ok": sum(r["ok"] for r in rs),
                    "swung": sum(r["swing_deg"] > SWUNG_DEG for r in rs),
                    "under_moved_over_5mm": sum(r["under_moved_mm"] > 5.0 for r in rs),
                    "median_swing_deg": float(np.median([r["swing_deg"] for r in rs])),
                }
    return table


def markdown(table: dict, header: str) -> str:
    lines = [
        header,
        "",
        "| variant | " + " | ".join((*SUPPORTS, "all")) + " |",
        "|---" * (len(SUPPORTS) + 2) + "|",
    ]
    for v, per in table.items():
        cells = [
            f"{c['ok']} / {c['n']} (swung {c['swung']}, under moved {c['under_moved_over_5mm']})" if c else ""
            for c in (per.get(s) for s in (*SUPPORTS, "all"))
        ]
        lines.append(f"| {v} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Cells: plate moves that ended on target (swung: the plate tilted > {SWUNG_DEG:.0f} deg in the fingers; "
        "under moved: the dish it rested on moved > 5 mm).",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--variants", nargs="+", default=["default"])
    p.add_argument("--supports", nargs="+", choices=SUPPORTS, default=list(SUPPORTS))
    p.add_argument("--spots", type=int, default=len(SPOTS), help=f"spots per support (1-{len(SPOTS)})")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    if not 1 <= args.spots <= len(SPOTS):
        p.error(f"--spots must be 1-{len(SPOTS)} (got {args.spots})")

    import torch

    from spot_maniskill.benchmark import grid_output, run_serially, write_grid_results
    from spot_maniskill.envs import worker_env

    grid_output(p, args.out, args.variants, parse_variant)
    torch.set_num_threads(1)
    env = worker_env("SpotTableBussing-v1", control_mode="pd_joint_pos")
    t0 = time.perf_counter()
    rows = run_serially(
        args.out / "rows.jsonl",
        list(itertools.product(args.variants, args.supports, range(args.spots))),
        lambda r: (r["variant"], r["support"], r["spot"]),
        lambda variant, support, spot: run_one(env, variant, support, spot),
        "plate pinches",
    )
    rows = [
        r
        for r in rows
        if r["variant"] in args.variants and r["support"] in args.supports and r["spot"] < args.spots
    ]
    table = summarize(rows, args.variants)
    header = (
        f"## Plate rim pinches by support ({args.spots} spots each)\n\n"
        f"{platform.machine()}, 1 process; wall {(time.perf_counter() - t0) / 60:.1f} min (this invocation)"
    )
    write_grid_results(args.out, table, markdown(table, header), len(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
