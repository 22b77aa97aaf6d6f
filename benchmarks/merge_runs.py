"""One table and plot from several runs on the same scenes and seeds (e.g. DP3's `evaluate` beside the
benchmark's SPOT and beam search).

    .venv/bin/python benchmarks/merge_runs.py benchmarks/results/dp3_blocks_heldout5 \\
        benchmarks/results/blocks_heldout5_closed --metric exec_closed --out benchmarks/results/blocks_heldout5_dp3_spot_beam

Reads each run's ``rows.jsonl`` and writes ``results.json``, ``results.md`` and ``success_by_length.png``
with `spot_maniskill.benchmark.write_results`, the aggregation every run uses. The runs must cover the
same (scene, seed) pairs and must not share a planner; otherwise it exits 2 naming the run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from spot_maniskill.benchmark import ROWS, latest_rows, read_rows, write_results


def load_run(run: Path) -> list[dict]:
    if not (run / ROWS).is_file():
        raise SystemExit(f"error: {run / ROWS} does not exist")
    rows = latest_rows(read_rows(run / ROWS))
    if not rows:
        raise SystemExit(f"error: {run / ROWS} has no rows")
    return rows


def machine(run: Path) -> str:
    path = run / "results.json"
    return json.loads(path.read_text())["info"].get("machine", "?") if path.is_file() else "?"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path, nargs="+", help="results folders")
    p.add_argument("--metric", action="append", help="success flags to report (default: exec_closed)")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    metrics = args.metric or ["exec_closed"]
    twice = sorted({str(r) for r in args.runs if args.runs.count(r) > 1})
    if twice:
        print(f"error: {', '.join(twice)} given twice", file=sys.stderr)
        return 2
    try:
        runs = {run: load_run(run) for run in args.runs}
    except SystemExit as e:
        print(e, file=sys.stderr)
        return 2
    pairs = {run: {(r["scene"], r["seed"]) for r in rows} for run, rows in runs.items()}
    first = args.runs[0]
    planners: dict[str, Path] = {}
    for run, rows in runs.items():
        if pairs[run] != pairs[first]:
            print(f"error: {run} covers other (scene, seed) pairs than {first}", file=sys.stderr)
            return 2
        for name in {r["planner"] for r in rows}:
            if name in planners:
                print(f"error: planner {name!r} is in both {planners[name]} and {run}", file=sys.stderr)
                return 2
            planners[name] = run
    rows = [r for rs in runs.values() for r in rs]
    info = {
        "runs": [str(r) for r in args.runs],
        "planners": {name: str(run) for name, run in planners.items()},
        "n_scene_seeds": len(pairs[first]),
        "machine": sorted({machine(r) for r in args.runs}),
    }
    header = f"## {', '.join(planners)} on the same {len(pairs[first])} (scene, seed) pairs\n\n" + "".join(
        f"- `{name}`: {run}\n" for name, run in planners.items()
    )
    write_results(args.out, rows, info, metrics, header)
    return 0


if __name__ == "__main__":
    sys.exit(main())
