"""How planning cost grows with the number of blocks and the optimal plan length, from benchmark rows.

    S=block_stacking
    .venv/bin/python -m spot_maniskill.benchmark --env SpotBlockStacking --planners spot beam --seeds 0 \
        --suite $S/n6/len2 $S/n6/len4 $S/n6/len6 $S/n6/len8 $S/n6/len10 --execute none --workers 2 \
        --out benchmarks/results/blocks_n6_plan
    .venv/bin/python benchmarks/horizon_scaling.py --results benchmarks/results/blocks_n4_plan \
        benchmarks/results/blocks_n5_plan benchmarks/results/blocks_n6_plan --out benchmarks/results/blocks_horizon

Reads each folder's ``rows.jsonl`` (the rows `spot_maniskill.benchmark` writes; the number of blocks N
comes from each row's scene file) and writes ``results.json``, ``results.md`` (a row per planner, N and
optimal plan length L: planning success, median and 95th-percentile planning seconds over the found plans,
mean generated and expanded nodes, closed-loop success where the rows were executed) and ``scaling.png``
(median planning time, expanded nodes and, where the rows were executed, closed-loop success against L, a
line per planner and N).
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from spot_maniskill.suites import SCENES_DIR


def load_rows(folders: list[Path]) -> list[dict]:
    """Every row of the folders' ``rows.jsonl``, with ``n_objects`` read from its scene file."""
    rows, objects_of = [], {}
    for folder in folders:
        path = Path(folder) / "rows.jsonl"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: missing (not a spot_maniskill.benchmark results folder)")
        for line in path.read_text().splitlines():
            row = json.loads(line)
            if "found" not in row:
                continue  # an error row
            scene = row["scene"]
            if scene not in objects_of:
                file = Path(scene) if Path(scene).is_absolute() else SCENES_DIR / scene  # as the rows name it
                objects_of[scene] = len(json.loads(file.read_text())["objects"])
            rows.append({**row, "n_objects": objects_of[scene]})
    return rows


def summarize(rows: list[dict]) -> list[dict]:
    """One entry per (planner, N, L)."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["planner"], r["n_objects"], r["plan_length_optimal"])].append(r)
    out = []
    for (planner, n, length), rs in sorted(groups.items()):
        found = [r for r in rs if r["found"]]
        seconds = [r["planning_s"] for r in found]
        closed = [r["exec_closed"] for r in rs if "exec_closed" in r]
        out.append(
            {
                "planner": planner,
                "n_objects": n,
                "plan_length": length,
                "scenes": len(rs),
                "found": len(found),
                "planning_s_median": float(np.median(seconds)) if seconds else None,
                "planning_s_p95": float(np.percentile(seconds, 95)) if seconds else None,
                "generated_mean": float(np.mean([r["generated"] for r in rs])),
                "expanded_mean": float(np.mean([r["expanded"] for r in rs])),
                "path_length_mean": float(np.mean([r["path_length"] for r in found])) if found else None,
                "closed_loop": sum(map(bool, closed)) if closed else None,
                "executed": len(closed) if closed else None,
            }
        )
    return out


def _fmt(x, spec=".2f"):
    return "–" if x is None else format(x, spec)


def markdown(entries: list[dict], folders: list[Path]) -> str:
    lines = [
        f"## Planning cost against blocks and plan length: {', '.join(str(f) for f in folders)}",
        "",
        "| planner | blocks | optimal length | planned | median / 95th pct planning s | generated | expanded | path length | closed loop |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for e in entries:
        closed = f"{e['closed_loop']} / {e['executed']}" if e["executed"] else "–"
        lines.append(
            f"| {e['planner']} | {e['n_objects']} | {e['plan_length']} | {e['found']} / {e['scenes']} | "
            f"{_fmt(e['planning_s_median'])} / {_fmt(e['planning_s_p95'])} | {e['generated_mean']:.0f} | "
            f"{e['expanded_mean']:.1f} | {_fmt(e['path_length_mean'])} | {closed} |"
        )
    return "\n".join(lines) + "\n"


def plot(entries: list[dict], path: Path) -> Path:
    from spot_maniskill.plotting import plt

    executed = any(e["executed"] for e in entries)
    fig, axes = plt.subplots(1, 3 if executed else 2, figsize=(15 if executed else 10, 4))
    series: dict[tuple, list[dict]] = defaultdict(list)
    for e in entries:
        series[(e["planner"], e["n_objects"])].append(e)
    for (planner, n), es in sorted(series.items()):
        es = [e for e in es if e["planning_s_median"] is not None]
        if not es:
            continue
        x = [e["plan_length"] for e in es]
        style = "-o" if planner == "spot" else "--s"
        axes[0].plot(x, [e["planning_s_median"] for e in es], style, label=f"{planner}, {n} blocks")
        axes[1].plot(x, [e["expanded_mean"] for e in es], style, label=f"{planner}, {n} blocks")
        run = [e for e in es if e["executed"]]
        if executed and run:
            rate = [e["closed_loop"] / e["executed"] for e in run]
            axes[2].plot([e["plan_length"] for e in run], rate, style, label=f"{planner}, {n} blocks")
    axes[0].set(xlabel="optimal plan length", ylabel="median planning s (found plans)")
    axes[1].set(xlabel="optimal plan length", ylabel="mean expanded nodes")
    if executed:
        axes[2].set(
            xlabel="optimal plan length", ylabel="closed-loop success (of the scenes)", ylim=(0, 1.02)
        )
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--results", type=Path, nargs="+", required=True, help="spot_maniskill.benchmark folders")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    try:
        rows = load_rows(args.results)
    except FileNotFoundError as e:
        p.error(str(e))
    entries = summarize(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(
        json.dumps({"results": [str(f) for f in args.results], "entries": entries}, indent=1)
    )
    md = markdown(entries, args.results)
    (args.out / "results.md").write_text(md)
    plot(entries, args.out / "scaling.png")
    print(md)


if __name__ == "__main__":
    main()
