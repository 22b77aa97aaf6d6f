"""Setting fallen cups upright across the arm's workspace: a cup laid on its side (or stood on its rim) at a
grid of spots and yaws, and the executor's righting step (`execution.righting`) run on it from its
segmented cloud alone, for grasp variants; whether the cup ends standing on the table.

    .venv/bin/python benchmarks/righting_reach.py --variants default rolls_0 rolls_0+no_dip_check \\
        --out benchmarks/results/righting_reach

Each scene is the two-bowl bussing set with the plate and both bowls stacked at the table's back corner
(``PARK``) and the cup lying on its flare at one of ``SPOTS`` (x -20..18 cm, y -22..22 cm; 0.41 to 0.82 m
from the robot's base), its lip pointing along one of ``YAWS_PER_SPOT`` directions (stepped 90 deg,
offset per spot). Variants: ``default`` (table bussing's executor as shipped), ``rolls_<a>_<b>...``
(`RightingConfig.rolls_deg`, e.g. ``rolls_0`` for the grasp square above the body only; ``m`` for a minus
sign: ``rolls_0_25_m25``) and ``no_dip_check`` (`ExecutorConfig.max_dip` off), joined with ``+``. The simulator's pose of the cup is read for building the scene and for judging
only: righted means the cup's axis within ``UPRIGHT_DEG`` of vertical, standing on the table.
Writes ``rows.jsonl`` (one row per variant and pose, resumable), ``results.json`` and ``results.md``.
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

from spot_maniskill import se3
from spot_maniskill.tasks.table_bussing.tableware import CUP, TABLEWARE

SPOTS = [(x, y) for x in (-0.2, -0.05, 0.1, 0.18) for y in (-0.22, 0.0, 0.22)]
YAWS_PER_SPOT = 4
PARK = (-0.36, 0.36)
UPRIGHT_DEG = 5.0
STANDING_MM = 5.0
"""The cup's centre within this of its standing height above the table."""


def lip_yaw(spot: int, k: int) -> float:
    """Direction (rad, world) the lying cup's lip points at pose ``k`` of ``spot``."""
    return 0.37 * spot + k * 2.0 * np.pi / YAWS_PER_SPOT


def scene_dict() -> dict:
    """The two-bowl bussing scene with the plate (id 0) and bowls stacked at ``PARK``, the cup (id 3) at the
    first spot (it is laid down after the reset)."""
    objects = [
        ("plate", [*PARK, 0.11446]),
        ("bowl", [*PARK, 0.06646]),
        ("bowl", [*PARK, 0.0325]),
        ("cup", [*SPOTS[0], 0.0425]),
    ]
    return {
        "format": "spot-maniskill-scene/1",
        "env_id": "SpotTableBussing-v1",
        "objects": [
            {"id": i, "class": c, "size": list(TABLEWARE[c].size), "pose": [*p, 1.0, 0.0, 0.0, 0.0]}
            for i, (c, p) in enumerate(objects)
        ],
        "goal": {"type": "stack_on_reference", "reference": 0},
        "meta": {"variant": "two_bowls"},
    }


def parse_variant(name: str) -> dict:
    """``default``, ``rolls_<a>_<b>...`` (degrees, ``m`` for minus) and ``no_dip_check``, joined with ``+``."""
    out: dict = {}
    for part in name.split("+"):
        if part == "default":
            continue
        if part == "no_dip_check":
            out["max_dip"] = None
            continue
        try:
            if not part.startswith("rolls_"):
                raise ValueError
            out["rolls_deg"] = tuple(float(a.replace("m", "-")) for a in part[6:].split("_"))
        except ValueError:
            raise ValueError(
                f"--variants: unknown variant {part!r} (default, rolls_<a>_<b>... with m for minus, "
                "no_dip_check; joined with +)"
            ) from None
    return out


POSES = ("lying", "upside_down")


def fallen_cup(pose: str, spot: int, k: int) -> tuple[np.ndarray, float]:
    """World rotation (3x3) and centre height of the cup laid down at pose ``k`` of ``spot``: on its side,
    its lip along `lip_yaw`; or standing on its rim, turned by the same yaw."""
    yaw = se3.rot_z(lip_yaw(spot, k))
    if pose == "lying":
        return yaw @ np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]), CUP.outer_radius + 0.01
    return yaw @ np.diag([1.0, -1.0, -1.0]), CUP.height / 2 + 0.003


def run_one(env, variant: str, pose: str, spot: int, k: int) -> dict:
    import sapien

    from spot_maniskill.execution import cheap_steps
    from spot_maniskill.execution.drive import drive
    from spot_maniskill.execution.executor import StepExecutor, executor_config_for
    from spot_maniskill.observation import observe
    from spot_maniskill.scene import Scene

    settings = parse_variant(variant)
    base = env.unwrapped
    env.reset(
        seed=0, options={"scene": Scene.from_dict(scene_dict(), source="righting"), "reconfigure": True}
    )
    config = executor_config_for(env)
    if "max_dip" in settings:
        config = replace(config, max_dip=settings["max_dip"])
    if "rolls_deg" in settings:
        config = replace(config, righting=replace(config.righting, rolls_deg=settings["rolls_deg"]))
    executor = StepExecutor(env, config)
    cup = 3
    R, z = fallen_cup(pose, spot, k)
    base.objects[cup].set_pose(sapien.Pose([*SPOTS[spot], z], se3.matrix_to_quat(R)))
    with cheap_steps(env):
        for _ in range(40):
            env.step(executor.hold_action())
    cloud = observe(env)
    seen_lying = executor.lying("cup", cloud.object_points(cup)) is not None

    def cup_pose() -> np.ndarray:
        return se3.pose_to_matrix(base.objects[cup].pose.raw_pose[0].cpu().numpy())

    start = cup_pose()
    t0 = time.perf_counter()
    result, _, _ = drive(env, executor.step_actions(cloud, cup, np.eye(4)))
    with cheap_steps(env):
        for _ in range(20):
            env.step(executor.hold_action())
    end = cup_pose()
    tilt = float(np.degrees(np.arccos(np.clip(end[2, 2], -1.0, 1.0))))
    standing = abs(end[2, 3] - CUP.height / 2) * 1000 <= STANDING_MM
    grasp = result.grasp if isinstance(result.grasp, dict) else {}
    return {
        "variant": variant,
        "spot": spot,
        "k": k,
        "xy": [round(float(v), 4) for v in start[:2, 3]],
        "base_distance_m": round(float(np.hypot(start[0, 3] + 0.615, start[1, 3])), 3),
        "lip_yaw_deg": round(float(np.degrees(np.arctan2(start[1, 2], start[0, 2]))), 1),
        "start_tilt_deg": round(float(np.degrees(np.arccos(np.clip(start[2, 2], -1.0, 1.0)))), 1),
        "pose": pose,
        "seen_lying": seen_lying,
        "seen_upside_down": not seen_lying
        and executor.upside_down("cup", cloud.object_points(cup)) is not None,
        "reason": result.reason,
        "righted": bool(tilt <= UPRIGHT_DEG and standing),
        "end_tilt_deg": round(tilt, 1),
        "moved_mm": round(1000 * float(np.linalg.norm(end[:2, 3] - start[:2, 3])), 1),
        "candidates_tried": result.candidates_tried,
        "roll_deg": grasp.get("roll_deg"),
        "failed_segments": grasp.get("failed_segments"),
        "step_s": round(time.perf_counter() - t0, 1),
    }


def summarize(rows: list[dict], variants: list[str]) -> dict:
    table = {}
    for v in variants:
        rs = [r for r in rows if r["variant"] == v]
        by_x = {}
        for spot_x in sorted({SPOTS[r["spot"]][0] for r in rs}):
            sub = [r for r in rs if SPOTS[r["spot"]][0] == spot_x]
            by_x[f"{spot_x:+.2f}"] = {"n": len(sub), "righted": sum(r["righted"] for r in sub)}
        reasons: dict[str, int] = {}
        for r in rs:
            if not r["righted"]:
                reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1
        table[v] = {
            "n": len(rs),
            "seen_lying": sum(r["seen_lying"] for r in rs),
            "righted": sum(r["righted"] for r in rs),
            "by_spot_x": by_x,
            "failures": reasons,
            "median_step_s": float(np.median([r["step_s"] for r in rs])) if rs else None,
        }
    return table


def markdown(tables: dict, header: str) -> str:
    return "\n".join([header, *(_pose_table(pose, table) for pose, table in tables.items())])


def _pose_table(pose: str, table: dict) -> str:
    xs = sorted({x for per in table.values() for x in per["by_spot_x"]}, key=float)
    lines = [
        "",
        f"### {pose.replace('_', ' ')}",
        "",
        "| variant | righted | "
        + " | ".join(f"x = {x} m" for x in xs)
        + " | not righted: reason | median step s |",
        "|---" * (len(xs) + 4) + "|",
    ]
    for v, per in table.items():
        cells = [
            f"{per['by_spot_x'][x]['righted']} / {per['by_spot_x'][x]['n']}" if x in per["by_spot_x"] else ""
            for x in xs
        ]
        reasons = ", ".join(f"{k} {n}" for k, n in sorted(per["failures"].items(), key=lambda kv: -kv[1]))
        lines.append(
            f"| {v} | **{per['righted']} / {per['n']}** | " + " | ".join(cells) + f" | {reasons or '-'} | "
            f"{per['median_step_s']:.1f} |"
        )
    lines += [
        "",
        f"Righted: the cup's axis within {UPRIGHT_DEG:.0f} deg of vertical and standing on the table after the "
        "step (simulator pose, judging only). Columns: the spot's x (the robot's base is at x = -0.615 m).",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--variants",
        nargs="+",
        default=["default"],
        help="default, rolls_<a>_<b>... (m: minus), no_dip_check; joined with +",
    )
    p.add_argument(
        "--poses", nargs="+", choices=POSES, default=["lying"], help="how the cup lies (default: lying)"
    )
    p.add_argument("--spots", type=int, default=len(SPOTS), help=f"spots (1-{len(SPOTS)}), from the first")
    p.add_argument("--out", type=Path, required=True, help="folder for rows.jsonl, results.json, results.md")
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
        list(itertools.product(args.variants, args.poses, range(args.spots), range(YAWS_PER_SPOT))),
        lambda r: (r["variant"], r.get("pose", "lying"), r["spot"], r["k"]),
        lambda variant, pose, spot, k: run_one(env, variant, pose, spot, k),
        "righting",
    )
    rows = [
        r
        for r in rows
        if r["variant"] in args.variants and r.get("pose", "lying") in args.poses and r["spot"] < args.spots
    ]
    table = {
        pose: summarize([r for r in rows if r.get("pose", "lying") == pose], args.variants)
        for pose in args.poses
    }
    header = (
        f"## Righting fallen cups ({args.spots} spots x {YAWS_PER_SPOT} directions)\n\n"
        f"{platform.machine()}, 1 process; wall {(time.perf_counter() - t0) / 60:.1f} min (this invocation)"
    )
    write_grid_results(args.out, table, markdown(table, header), len(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
