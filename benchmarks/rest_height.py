"""How high the support snap rests a dish it places on a tower: every tower's top dish of a table-bussing
scene is snapped onto every other tower's top dish that accepts it, from the scene's initial segmented cloud,
and the target height is compared with the dish's rest height there (the tableware's column model,
`tableware.rest_offset`, on the simulator's pose of the lower dish).

    .venv/bin/python benchmarks/rest_height.py --suite table_bussing/holdout/seven_dishes/random \\
        --out benchmarks/results/rest_height_seven_dishes

Two rest rules on the same centred placement: ``revolved``, the shipped snap
(`refinement.snap_to_support`, which rests dishes with `shapes.revolved_rest_shift`), and ``neighbourhood``
(`shapes.drop_to_contact`, the drop onto points a few mm apart horizontally, with the snap's floor guard). A positive
error is a target above the rest (the dish is released higher and falls), a negative one below it (the arm
presses the dish into the one under it); both include the rules' 2 mm gap. A dish moved off a tower stood
in or on another one when seen, so its bottom may be hidden: rows say whether the moved dish stood alone
(``free``). Simulator poses build the scenes and give the rest heights, nothing else.
Writes ``rows.jsonl`` (one row per scene, resumable), ``results.json`` and ``results.md``.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

RULES = ("revolved", "neighbourhood")


def run_one(env_cache: dict, key: str) -> dict:
    """The snapped target heights' errors (mm) for every (moved top dish, other tower's top dish) pair of
    the scene ``key`` (`benchmark.scene_key`)."""
    from spot_maniskill import se3
    from spot_maniskill.envs import worker_env
    from spot_maniskill.learning.refinement import _tower_top, snap_to_support
    from spot_maniskill.observation import observe
    from spot_maniskill.scene import Scene
    from spot_maniskill.shapes import drop_to_contact, object_corners
    from spot_maniskill.suites import suite_path
    from spot_maniskill.tasks.table_bussing.rules import ACCEPTS
    from spot_maniskill.tasks.table_bussing.tableware import TABLEWARE, rest_offset

    scene = Scene.load(suite_path(key))
    variant = scene.meta["variant"]
    if env_cache.get("variant") != variant:
        if "env" in env_cache:
            env_cache["env"].close()
        env_cache.update(variant=variant, env=worker_env("SpotTableBussing-v1", variant=variant))
    env = env_cache["env"]
    obs, _ = env.reset(seed=0, options={"scene": scene, "reconfigure": True})
    cloud = observe(env, obs)
    corners = dict(zip(cloud.movable_ids, object_corners(cloud, cloud.movable_ids)))
    poses = env.unwrapped.object_poses()[0].numpy()
    cls = {o.id: o.cls for o in scene.objects}
    pairs = []
    for moved_tower in scene.meta["towers"]:
        m = moved_tower[-1]
        for host_tower in scene.meta["towers"]:
            h = host_tower[-1]
            if host_tower is moved_tower or (cls[h], cls[m]) not in ACCEPTS:
                continue
            upper, lower = TABLEWARE[cls[m]], TABLEWARE[cls[h]]
            Pm, Ph = se3.pose_to_matrix(poses[m]), se3.pose_to_matrix(poses[h])
            rest_z = Ph[2, 3] - lower.height / 2 + rest_offset(upper, lower) + upper.height / 2
            shift = corners[h][:, :2].mean(0) - corners[m][:, :2].mean(0)
            T = se3.make_transform(np.eye(3), [*shift, rest_z + 0.1 - Pm[2, 3]])  # 10 cm over the rest
            host = _tower_top(se3.apply(T, corners[m])[:, :2].mean(0), corners, m)
            if host is None:
                continue
            snapped = snap_to_support(T, cloud, m, corners, 0)  # the revolved rest
            # the neighbourhood drop on the same centred placement, with the snap's floor guard
            pts = se3.apply(T, cloud.object_points(m).astype(np.float64))
            dz = drop_to_contact(pts, cloud.points[cloud.object_ids != m])
            floor = float(host[1][:, 2].min()) - float(pts[:, 2].min())
            dz = floor if dz is None else max(dz, floor)
            pairs.append(
                {
                    "moved": cls[m],
                    "host": cls[h],
                    "free": len(moved_tower) == 1,
                    "host_level": len(host_tower),
                    "revolved_mm": round(1000 * ((snapped @ Pm)[2, 3] - rest_z), 2),
                    "neighbourhood_mm": round(1000 * ((T @ Pm)[2, 3] + dz - rest_z), 2),
                }
            )
    return {"scene": key, "pairs": pairs}


def summarize(rows: list[dict]) -> dict:
    """Per (moved, host, free): count and each rule's median, min and max error (mm)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        for p in r["pairs"]:
            groups.setdefault((p["moved"], p["host"], p["free"]), []).append(p)
    table = {}
    for (moved, host, free), ps in sorted(groups.items()):
        entry = {"n": len(ps)}
        for rule in RULES:
            e = np.array([p[f"{rule}_mm"] for p in ps])
            entry[rule] = {"median": float(np.median(e)), "min": float(e.min()), "max": float(e.max())}
        table[f"{moved} on {host}, {'free' if free else 'from a tower'}"] = entry
    return table


def markdown(table: dict, header: str) -> str:
    lines = [
        header,
        "",
        "| moved dish on host | n | revolved: median [min, max] mm | neighbourhood: median [min, max] mm |",
        "|---|---|---|---|",
    ]
    for name, e in table.items():
        cells = [f"{e[r]['median']:+.1f} [{e[r]['min']:+.1f}, {e[r]['max']:+.1f}]" for r in RULES]
        lines.append(f"| {name} | {e['n']} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--suite", nargs="+", required=True, help="table-bussing scene files or folders")
    p.add_argument("--out", type=Path, required=True, help="folder for rows.jsonl, results.json, results.md")
    args = p.parse_args(argv)

    from spot_maniskill.benchmark import grid_output, run_serially, scene_key, write_grid_results
    from spot_maniskill.suites import suite_files

    try:
        keys = [scene_key(f) for f in suite_files(args.suite)]
    except FileNotFoundError as e:
        p.error(f"--suite: {e}")
    grid_output(p, args.out, [], lambda v: {})
    env_cache: dict = {}
    t0 = time.perf_counter()
    rows = run_serially(
        args.out / "rows.jsonl",
        [(k,) for k in keys],
        lambda r: (r["scene"],),
        lambda k: run_one(env_cache, k),
        "rest heights",
    )
    wanted = set(keys)
    rows = [r for r in rows if r["scene"] in wanted]
    table = summarize(rows)
    header = (
        f"## Support snap: target height against the rest height ({len(rows)} scenes)\n\n"
        f"{platform.machine()}, 1 process; wall {(time.perf_counter() - t0) / 60:.1f} min (this invocation)"
    )
    write_grid_results(args.out, table, markdown(table, header), len(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
