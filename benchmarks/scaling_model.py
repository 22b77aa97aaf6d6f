"""Wall time of a benchmark run against worker count, modelled from a finished run's per-job times.

    .venv/bin/python benchmarks/scaling_model.py benchmarks/results/packing_spot_seed0-99 \\
        --startup 12 --per-row 0.01 --workers 1 2 4 8 16 32 64 100 128

Each job takes the wall time its row records (``wall_s``; rows without it: planning plus execution
seconds). The jobs are handed out in the run's order to whichever worker is free first, as both backends
do; every worker first pays ``--startup`` seconds (process or actor start, env creation, model loading),
and the driver spends ``--per-row`` seconds on each finished row (appending it, rewriting the
aggregates), one row at a time. Prints a markdown table: workers, modelled wall time, speed-up and
efficiency, and the shares of the wall time that start-up and the longest single job take (neither
shrinks with more workers).
"""

from __future__ import annotations

import argparse
import heapq
import json
from pathlib import Path

import numpy as np


def job_seconds(row: dict) -> float:
    if "wall_s" in row:
        return float(row["wall_s"])
    return float(row.get("planning_s") or 0.0) + sum(
        float(row[k]) for k in ("exec_open_s", "exec_closed_s") if row.get(k) is not None
    )


def model_wall(durations: list[float], workers: int, startup: float, per_row: float) -> float:
    """Wall seconds of list scheduling ``durations`` on ``workers`` after ``startup``, the driver handling
    the finished rows one at a time."""
    free = [startup] * workers
    heapq.heapify(free)
    ends = []
    for d in durations:
        t = heapq.heappop(free) + d
        ends.append(t)
        heapq.heappush(free, t)
    driver = 0.0
    for t in sorted(ends):
        driver = max(driver, t) + per_row
    return driver


def read_durations(run: Path) -> list[float]:
    if (run / "rows.jsonl").exists():
        rows = [json.loads(line) for line in (run / "rows.jsonl").read_text().splitlines() if line.strip()]
    else:  # a folder written before rows were streamed
        rows = json.loads((run / "rows.json").read_text())
    return [job_seconds(r) for r in rows if "error" not in r]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="a benchmark --out folder (its rows)")
    p.add_argument("--startup", type=float, required=True, help="seconds a worker needs before its first job")
    p.add_argument("--per-row", type=float, default=0.01, help="driver seconds per finished row")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4, 8, 16, 32, 64, 100, 128])
    args = p.parse_args(argv)
    durations = read_durations(args.run)
    total = sum(durations)
    print(
        f"{args.run}: {len(durations)} jobs, {total / 3600:.2f} h of job time; median {np.median(durations):.1f} s, "
        f"95th pct {np.percentile(durations, 95):.1f} s, longest {max(durations):.1f} s; start-up "
        f"{args.startup:g} s, driver {args.per_row * 1000:g} ms per row\n"
    )
    print("| workers | modelled wall | speed-up | efficiency | start-up share | longest job share |")
    print("|---|---|---|---|---|---|")
    one = model_wall(durations, 1, args.startup, args.per_row)
    for n in args.workers:
        wall = model_wall(durations, n, args.startup, args.per_row)
        print(
            f"| {n} | {wall / 60:.1f} min | {one / wall:.1f}× | {one / wall / n:.0%} | "
            f"{args.startup / wall:.0%} | {max(durations) / wall:.0%} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
