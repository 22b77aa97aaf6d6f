"""Table bussing planning at scale, with every failure classified from what the search logged.

    .venv/bin/python benchmarks/bussing_failures.py --suite table_bussing/diagnose --workers 2 \
        --out benchmarks/results/bussing_failures_diagnose

Each scene is reset (seed ``--seed``), observed and planned with the default planner and the shipped
models, with the search's trace on (`SearchState.trace`: every object's proposals at every expansion,
their hosts and which feasibility checks they pass). The scene's symbolic start state (its towers) and
the exact breadth-first distances of `tasks.table_bussing.samplers` are the reference: a node is on an
optimal path when the state read from its boxes is one move closer to the goal than its parent's. For a
failed search, the deepest expanded node on an optimal path is where the search lost its way, and the
needed moves there (to any state one move closer) were

- ``never_proposed``: no proposal of the needed object lands on the needed host (or the table);
  ``wrong_height`` when one lies over the host's footprint but at another height (resting on an object
  below the host, or lowered into it);
  ``object_excluded`` when the object was the last one moved (it cannot move twice in a row) or the
  object suggester pruned it;
- ``pruned:<rule>``: proposed, and dropped by that feasibility check (``overhang``, ``class``,
  ``centred``); ``cut_by_k`` when feasible but not among the first k feasible proposals;
- ``costed_out``: a child makes the move (without colliding, `MAX_DROP_COLLISION`) and lowers h, but its cost kept it off the open list's front;
- ``heuristic``: a child makes the move but h does not fall: the heuristic leads elsewhere;
- ``unparsed``: the start state read from the cloud is not the scene's (or not a valid state).

Writes ``rows.jsonl`` (one row per scene), ``results.json`` and ``results.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from spot_maniskill.benchmark import plan_fields
from spot_maniskill.learning.loading import MODEL_SETS
from spot_maniskill.parallel import add_parallel_arguments, config_from_args, run_parallel
from spot_maniskill.planners.collision import disc_host
from spot_maniskill.suites import SCENES_DIR, suite_files
from spot_maniskill.tasks.table_bussing.samplers import plan_lengths, successors

MAX_DROP_COLLISION = 0.1
"""A child whose moved points collide more than this (drop ratio) is not read as stacked: its boxes
overlap a neighbour's without resting on it."""


def symbolic_state(boxes: np.ndarray, radius: np.ndarray, ids: list[int]) -> frozenset | None:
    """The towers (object ids bottom -> top) read from one arrangement's boxes (M, 2, 3); None if two
    objects rest on one host or the hosts form a cycle."""
    host = {ids[j]: int(disc_host(boxes[None], radius, j)[0]) for j in range(len(ids))}
    host = {o: (ids[h] if h >= 0 else None) for o, h in host.items()}
    above = defaultdict(list)
    for o, h in host.items():
        if h is not None:
            above[h].append(o)
    if any(len(v) > 1 for v in above.values()):
        return None
    towers = []
    for base in (o for o, h in host.items() if h is None):
        tower = [base]
        while above.get(tower[-1]):
            tower.append(above[tower[-1]][0])
            if len(tower) > len(ids):
                return None
        towers.append(tuple(tower))
    if sum(len(t) for t in towers) != len(ids):
        return None
    return frozenset(towers)


def move_between(a: frozenset, b: frozenset) -> tuple[int, int | None]:
    """The (object, new host or None for the table) of the one move from state ``a`` to ``b``."""
    where = {o: (t[i - 1] if i else None) for t in b for i, o in enumerate(t)}
    before = {o: (t[i - 1] if i else None) for t in a for i, o in enumerate(t)}
    moved = [o for o in where if where[o] != before[o]]
    assert len(moved) == 1, (a, b)
    return moved[0], where[moved[0]]


def classify(search, scene, dist: dict, classes: tuple[str, ...]) -> dict:
    """Where and why a failed search missed the optimal path (module docstring)."""
    pb = search.problem
    ids, radius = pb.ids, pb.radius0
    nodes = search.nodes
    state = {}

    def state_of(n):
        if n.id not in state:
            state[n.id] = symbolic_state(n.boxes, radius, ids)
        return state[n.id]

    root = search.root
    towers = frozenset(tuple(t) for t in scene.meta.get("towers", []))
    s0 = state_of(root)
    if s0 is None or s0 not in dist or (towers and s0 != towers):
        return {
            "class": "unparsed",
            "read": sorted(map(list, s0)) if s0 else None,
            "scene": sorted(map(list, towers)),
        }
    # deepest expanded node on an optimal chain
    best, frontier = root, [root]
    while frontier:
        nxt = []
        for n in frontier:
            if not n.expanded:
                continue
            if n.depth > best.depth or (n.depth == best.depth and n.f < best.f):
                best = n
            for c in n.children:
                kid = nodes[c]
                s = state_of(kid)
                if s is not None and s in dist and dist[s] == dist[state_of(n)] - 1:
                    nxt.append(kid)
        frontier = nxt
    s = state_of(best)
    need = [move_between(s, t) for t in successors(s, classes) if dist.get(t) == dist[s] - 1]
    out = {"depth": best.depth, "remaining": dist[s], "state": sorted(map(list, s)), "needed": need}
    # a child that makes a needed move?
    kids = [nodes[c] for c in best.children]
    making = [
        k
        for k in kids
        if state_of(k) is not None
        and dist.get(state_of(k)) == dist[s] - 1
        and k.costs.get("collision_drop", 0.0) <= MAX_DROP_COLLISION
    ]
    if making:
        k = min(making, key=lambda n: n.f)
        expanded_f = [n.f for n in nodes if n.expanded]
        out.update(
            child_h=k.h,
            node_h=best.h,
            child_f=k.f,
            child_g_step=k.costs.get("g_step"),
            max_expanded_f=max(expanded_f) if expanded_f else None,
        )
        out["class"] = "heuristic" if k.h >= best.h - 1e-9 else "costed_out"
        return out
    records = [r for r in (search.state.trace or []) if r["node"] == best.id]
    verdicts = []
    for obj, host in need:
        rec = next((r for r in records if r["object"] == obj), None)
        if rec is None:  # the object was not asked for placements here
            verdicts.append("object_excluded")
            continue
        hosts = np.array([ids[h] if h >= 0 else -1 for h in rec["host"]])
        hit = np.flatnonzero(hosts == (-1 if host is None else host))
        if len(hit) == 0 and host is not None:  # over the host's footprint, but resting on something else?
            h = ids.index(host)
            centre = best.boxes[h].mean(axis=0)[:2]
            over = np.linalg.norm(rec["centre"][:, :2] - centre, axis=1) < radius[h]
            if over.any():
                verdicts.append("wrong_height")
                continue
        if len(hit) == 0:
            verdicts.append("never_proposed")
            continue
        ok = np.ones(len(hosts), dtype=bool)
        why = None
        for rule, passes in rec["passes"].items():
            if not (ok[hit] & ~passes[hit]).all():
                ok &= passes
                continue
            why = f"pruned:{rule}"
            break
        if why is None:
            feasible = np.flatnonzero(ok)
            why = "cut_by_k" if not np.isin(hit, feasible[: rec["k"]]).any() else "kept_but_other_state"
        verdicts.append(why)
    order = [
        "kept_but_other_state",
        "cut_by_k",
        "pruned:centred",
        "pruned:class",
        "pruned:overhang",
        "wrong_height",
        "never_proposed",
        "object_excluded",
    ]
    out["verdicts"] = verdicts
    out["class"] = min(verdicts, key=order.index) if verdicts else "never_proposed"
    if out["class"] == "object_excluded":
        out["why_excluded"] = "moved last" if any(best.moved == o for o, _ in need) else "object suggester"
    return out


def run_one(job: dict) -> dict:
    import torch

    torch.set_num_threads(1)
    from spot_maniskill.envs import worker_env
    from spot_maniskill.observation import observe
    from spot_maniskill.pipeline import build_planner
    from spot_maniskill.scene import Scene

    scene = Scene.from_dict(job["scene_data"], source=job["key"])
    env = worker_env(scene.env_id)
    row = {
        "scene": job["key"],
        "variant": scene.meta.get("variant"),
        "plan_length_optimal": scene.meta.get("plan_length"),
    }
    try:
        obs, _ = env.reset(seed=job["seed"], options={"scene": scene, "reconfigure": True})
        cloud = observe(env, obs)
        planner = build_planner(scene.env_id, scene.goal, models=job["models"])
        search = planner.search(cloud, np.random.default_rng(job["seed"]))
        search.state.trace = []
        t0 = time.perf_counter()
        plan = search.run()
        row.update(plan_fields(plan, time.perf_counter() - t0))
        if not plan.found:
            classes = tuple(cloud.classes[i] for i in sorted(i for i in cloud.classes if i >= 0))
            dist = plan_lengths(classes, int(scene.goal["reference"]))
            row["failure"] = classify(search, scene, dist, classes)
    except Exception as e:  # noqa: BLE001 - a row, not a crash
        row["error"] = f"{type(e).__name__}: {e}"
    return row


def scene_files(suites: list[str]) -> list[tuple[str, Path]]:
    """(key, path) of every scene file of ``suites``: the key relative to the shipped scenes where it lies there."""
    return [
        (str(f.relative_to(SCENES_DIR)) if f.is_relative_to(SCENES_DIR) else str(f), f)
        for f in suite_files(suites)
    ]


def summarize(rows: list[dict], info: dict) -> tuple[dict, str]:
    by = defaultdict(list)
    for r in rows:
        by[(r["variant"], r["plan_length_optimal"])].append(r)
    table = []
    for (v, n), rs in sorted(by.items()):
        ok = [r for r in rs if r.get("found")]
        ts = sorted(r["planning_s"] for r in ok)
        table.append(
            {
                "variant": v,
                "length": n,
                "n": len(rs),
                "found": len(ok),
                "median_s": statistics.median(ts) if ts else None,
                "p95_s": ts[min(len(ts) - 1, int(0.95 * len(ts)))] if ts else None,
                "longer": sum(1 for r in ok if r["path_length"] > n),
            }
        )
    fails = [r for r in rows if not r.get("found")]
    classes = Counter(r.get("failure", {}).get("class", "error" if "error" in r else "?") for r in fails)
    fail_s = [r["planning_s"] for r in fails if "planning_s" in r]
    agg = {
        "info": info,
        "table": table,
        "n": len(rows),
        "found": len(rows) - len(fails),
        "failure_classes": dict(classes),
        "failure_seconds_max": max(fail_s) if fail_s else None,
        "failures": fails,
    }
    md = [
        f"## Table bussing planning: {', '.join(info['suites'])}",
        "",
        f"seed {info['seed']}; {info['machine']}; {info['workers']} workers; wall {info['wall_s'] / 60:.1f} min",
        "",
        f"**planned {agg['found']} / {agg['n']}**",
        "",
        "| variant | optimal length | n | planned | median s | 95th pct s | longer than optimal |",
        "|---|---|---|---|---|---|---|",
    ]

    def fmt(x):
        return f"{x:.2f}" if x is not None else "—"

    for t in table:
        md.append(
            f"| {t['variant']} | {t['length']} | {t['n']} | {t['found']} | {fmt(t['median_s'])} | {fmt(t['p95_s'])} | {t['longer']} |"
        )
    md += ["", "Failures by class:", ""] + [f"- {c}: {k}" for c, k in classes.most_common()]
    if fail_s:
        md.append(f"- slowest failure: {max(fail_s):.1f} s")
    md += [
        "",
        "| scene | class | depth reached | moves left | needed (object, host) | detail |",
        "|---|---|---|---|---|---|",
    ]
    for r in fails:
        f = r.get("failure", {})
        detail = {
            k: (round(v, 3) if isinstance(v, float) else v)
            for k, v in f.items()
            if k in ("child_h", "node_h", "child_g_step", "verdicts", "why_excluded", "read")
        }
        md.append(
            f"| {r['scene']} | {f.get('class', r.get('error'))} | {f.get('depth')} | {f.get('remaining')} | {f.get('needed')} | {detail} |"
        )
    return agg, "\n".join(md) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--suite",
        nargs="+",
        required=True,
        help="scene files or folders (searched recursively), as paths or relative to the shipped scenes (assets/scenes)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--models", choices=MODEL_SETS, default="sim", help="model set (default: %(default)s)")
    add_parallel_arguments(p)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    parallel = config_from_args(p, args)
    try:
        files = scene_files(args.suite)
    except FileNotFoundError as e:
        p.error(f"--suite: {e}")
    args.out.mkdir(parents=True, exist_ok=True)
    jobs = [
        {"key": k, "scene_data": json.loads(f.read_text()), "seed": args.seed, "models": args.models}
        for k, f in files
    ]
    t0 = time.perf_counter()
    rows = []
    with (args.out / "rows.jsonl").open("w") as fh:
        for i, r in enumerate(run_parallel(run_one, jobs, parallel), 1):
            job = jobs[r.index]
            meta = job["scene_data"].get("meta", {})
            row = r.value
            if r.error is not None:  # its worker crashed: a row all the same
                row = {"scene": job["key"], "variant": meta.get("variant"), "error": r.error}
                row["plan_length_optimal"] = meta.get("plan_length")
            rows.append(row)
            fh.write(json.dumps(row) + "\n")
            fh.flush()
            what = "found" if row.get("found") else row.get("failure", {}).get("class", row.get("error"))
            print(f"[{i}/{len(jobs)}] {row['scene']}: {what} ({row.get('planning_s', 0):.1f} s)", flush=True)
    info = {
        "suites": args.suite,
        "seed": args.seed,
        "models": args.models,
        "workers": args.workers,
        "backend": args.backend,
        "wall_s": time.perf_counter() - t0,
        "machine": f"{platform.machine()}, {os.cpu_count()} CPU cores, no GPU",
    }
    rows.sort(key=lambda r: r["scene"])
    agg, md = summarize(rows, info)
    (args.out / "results.json").write_text(json.dumps(agg, indent=1, default=str))
    (args.out / "results.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
