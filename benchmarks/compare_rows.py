"""Whether two benchmark runs gave the same rows, timing fields aside, and their wall-time ratio.

    .venv/bin/python benchmarks/compare_rows.py benchmarks/results/blocks_piles_pool \\
        benchmarks/results/blocks_piles_ray

Rows are matched by (scene, planner, seed); every field but the wall-time measurements (``TIMING``) must
be equal. Prints the number of rows, those that differ (with the first differing fields) and each run's
``wall_s`` from ``results.json``; exits 1 when any row differs or is missing from one run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

TIMING = ("planning_s", "timing", "wall_s", "exec_open_s", "exec_closed_s")


def load(run: Path) -> dict[tuple, dict]:
    rows = [json.loads(line) for line in (run / "rows.jsonl").read_text().splitlines() if line.strip()]
    return {
        (r["scene"], r["planner"], r["seed"]): {k: v for k, v in r.items() if k not in TIMING} for r in rows
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    args = p.parse_args(argv)
    a, b = load(args.a), load(args.b)
    differ = []
    for key in sorted(set(a) | set(b)):
        if key not in a or key not in b:
            differ.append((key, ["missing in " + (str(args.a) if key not in a else str(args.b))]))
        elif a[key] != b[key]:
            differ.append(
                (key, sorted(k for k in set(a[key]) | set(b[key]) if a[key].get(k) != b[key].get(k)))
            )
    walls = [json.loads((r / "results.json").read_text())["info"]["wall_s"] for r in (args.a, args.b)]
    print(f"{len(set(a) | set(b))} rows, {len(differ)} differ (timing fields aside)")
    for key, fields in differ[:10]:
        print(f"  {key}: {', '.join(fields)}")
    print(f"wall: {args.a} {walls[0]:.1f} s, {args.b} {walls[1]:.1f} s, ratio {walls[1] / walls[0]:.3f}")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
