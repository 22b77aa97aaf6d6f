"""Merge benchmark runs of one configuration made in parts (e.g. seeds 0-9, then 10-49) into one results folder.

    .venv/bin/python benchmarks/merge_runs.py out/bench/part1 out/bench/part2 --out benchmarks/results/NAME

Reads each part's ``rows.json`` and ``results.json``, checks that env, planners and suggesters agree, and
writes ``rows.json``, ``results.json`` (info: the union of seeds, the summed wall time, the parts),
``results.md`` and ``success_by_length.png`` exactly as `spot_maniskill.benchmark` does.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from spot_maniskill.benchmark import result_metrics, write_results

SAME = ("env_id", "planners", "placement", "object_suggester", "deviation", "execute")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("parts", nargs="+", type=Path)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    rows, infos = [], []
    for part in args.parts:
        rows += json.loads((part / "rows.json").read_text())
        infos.append(json.loads((part / "results.json").read_text())["info"])
    for key in SAME:
        if any(i[key] != infos[0][key] for i in infos):
            raise SystemExit(f"the parts differ in {key}: {[i[key] for i in infos]}")
    info = dict(infos[0])
    info["seeds"] = sorted({s for i in infos for s in i["seeds"]})
    info["suites"] = sorted({s for i in infos for s in i["suites"]})
    info["wall_s"] = sum(i["wall_s"] for i in infos)
    info["parts"] = [str(p) for p in args.parts]
    seeds = info["seeds"]
    header = (
        f"## {info['env_id']}: {', '.join(info['suites'])}\n\nplacement={info['placement']}, object suggester="
        f"{info['object_suggester']}, deviation={info['deviation']}; seeds {seeds[0]}-{seeds[-1]} ({len(seeds)}); "
        f"{info['machine']}; {info['workers']} workers; wall {info['wall_s'] / 60:.1f} min in {len(infos)} parts"
    )
    write_results(args.out, rows, info, result_metrics(info["env_id"], info["execute"]), header)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
