"""Merge benchmark runs of one configuration made in separate folders (e.g. seeds 0-24 and 25-49 run side by
side) into one results folder.

    .venv/bin/python benchmarks/merge_runs.py out/bench/part1 out/bench/part2 --out benchmarks/results/NAME

Runs one after another need no merging: re-running `spot_maniskill.benchmark` into the same ``--out`` resumes
(skips the (scene, planner, seed) rows already there). Two runs at once must not share a folder, hence this.

Reads each part's ``rows.jsonl`` and ``results.json``, checks that the rows' settings (env, placement, object
suggester, deviation, disabled priors, execute, max replans) and the planners agree, and writes ``rows.jsonl``
(one row per (scene, planner, seed); a row without an error wins over an error row), ``results.json`` (info:
the union of seeds and suites, the summed wall time, the parts, whether every part completed), ``results.md``
and ``success_by_length.png`` as `spot_maniskill.benchmark` does. Exits 1 when a merged row is an error row.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from spot_maniskill.benchmark import (
    ROWS,
    latest_rows,
    read_rows,
    result_metrics,
    settings_conflict,
    write_results,
)
from spot_maniskill.task import get_task

SAME = ("env_id", "planners", "placement", "object_suggester", "deviation", "execute")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("parts", nargs="+", type=Path)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    rows, infos = [], []
    for part in args.parts:
        if not (part / ROWS).exists() or not (part / "results.json").exists():
            p.error(f"{part}: no {ROWS} and results.json (not a results folder of the current benchmark)")
        try:
            part_rows = read_rows(part / ROWS)
        except ValueError as e:
            p.error(str(e))
        if rows and part_rows and (problem := settings_conflict(part_rows, rows[0]["settings"], part)):
            p.error(problem)
        rows += part_rows
        infos.append(json.loads((part / "results.json").read_text())["info"])
    if not rows:
        p.error("the parts hold no rows")
    if problem := settings_conflict(rows, rows[0]["settings"], args.parts[0]):
        p.error(problem)  # rows of one part that disagree among themselves
    for key in SAME:
        if any(i[key] != infos[0][key] for i in infos):
            p.error(f"the parts differ in {key}: {[i[key] for i in infos]}")
    rows = latest_rows(rows)
    info = dict(infos[0])
    info["seeds"] = sorted({s for i in infos for s in i["seeds"]})
    info["suites"] = sorted({s for i in infos for s in i["suites"]})
    info["wall_s"] = sum(i["wall_s"] for i in infos)
    info["parts"] = [str(p) for p in args.parts]
    info["n_jobs"] = sum(i.get("n_jobs", 0) for i in infos)
    info["n_rows"] = len(rows)
    info["n_error_rows"] = sum("error" in r for r in rows)
    info["completed"] = all(i.get("completed", False) for i in infos)
    seeds = info["seeds"]
    header = (
        f"## {info['env_id']}: {', '.join(info['suites'])}\n\nplacement={info['placement']}, object suggester="
        f"{info['object_suggester']}, deviation={info['deviation']}, priors off: "
        f"{', '.join(info.get('disabled_priors', [])) or 'none'}; seeds {seeds[0]}-{seeds[-1]} ({len(seeds)}); "
        f"{info['machine']}; {info['workers']} workers; wall {info['wall_s'] / 60:.1f} min in {len(infos)} parts"
        f"\n\n{len(rows)} rows ({info['n_error_rows']} error rows) of {info['n_jobs']} jobs: "
        + ("every part complete" if info["completed"] else "**a part is incomplete**")
    )
    args.out.mkdir(parents=True, exist_ok=True)
    tmp = args.out / f".{ROWS}.{os.getpid()}.tmp"
    tmp.write_text("".join(json.dumps(r, default=str) + "\n" for r in rows))
    os.replace(tmp, args.out / ROWS)
    metrics = result_metrics(info["execute"], list(get_task(info["env_id"]).episode_rules))
    agg = write_results(args.out, rows, info, metrics, header)
    return 1 if agg["errors"]["n"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
