"""`python -m spot_maniskill.benchmark`: plan (and execute) scene suites over planners and seeds.

    python -m spot_maniskill.benchmark --env SpotBlockStacking \
        --suite block_stacking/len2 block_stacking/len3 block_stacking/len4 \
        --planners spot beam --seeds 0 1 2 3 4 --execute closed --workers 2 --out benchmarks/results/blocks

Every (scene, planner, seed) runs in a worker process (one env per process): reset to the scene, render
the segmented cloud, plan, and optionally execute the plan with the Panda (``--execute open``, ``closed``
or ``both``: open and closed loop from the same initial state). Writes ``rows.json`` (one row per run),
``results.json`` (aggregates) and ``results.md``: success per planner as mean ± 95 % CI over seeds
(1.96 σ/√n, σ the population std of the per-seed rates, as the paper), success by optimal plan length,
and search time / generated / expanded nodes by plan length, plus ``success_by_length.png``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from spot_maniskill.execution.closed_loop import DEFAULT_MAX_REPLANS
from spot_maniskill.priors import UnknownPriorError, add_prior_arguments, disabled_priors
from spot_maniskill.suites import SCENES_DIR

_ENV_CACHE: dict = {}


def _env(env_id: str):
    if env_id not in _ENV_CACHE:
        from spot_maniskill.envs import make_env

        _ENV_CACHE[env_id] = make_env(env_id, control_mode="pd_joint_pos")
    return _ENV_CACHE[env_id]


def run_one(job: dict) -> dict:
    """Plan (and execute) one scene with one planner and seed; never raises (errors become rows)."""
    import torch

    torch.set_num_threads(1)
    from spot_maniskill.execution.closed_loop import execute_plan
    from spot_maniskill.observation import observe
    from spot_maniskill.pipeline import build_planner
    from spot_maniskill.scene import Scene
    from spot_maniskill.task import get_task

    row = {k: job[k] for k in ("planner", "seed", "placement")}
    path = Path(job["scene"])
    row["scene"] = str(path.relative_to(SCENES_DIR)) if path.is_relative_to(SCENES_DIR) else str(path)
    try:
        scene = Scene.load(job["scene"])
        row["plan_length_optimal"] = scene.meta.get("plan_length")
        task = get_task(job["env_id"])
        env = _env(job["env_id"])
        obs, _ = env.reset(seed=job["seed"], options={"scene": scene})
        cloud = observe(env, obs)
        planner = build_planner(
            task.env_id,
            scene.goal,
            job["planner"],
            job["placement"],
            job["object_suggester"],
            job["deviation"],
            disabled_priors=job["disabled_priors"],
        )
        rng = np.random.default_rng(job["seed"])
        t0 = time.perf_counter()
        plan = planner.plan(cloud, rng)
        row.update(
            found=plan.found,
            path_length=len(plan.steps) if plan.found else None,
            planning_s=time.perf_counter() - t0,
            generated=plan.stats.generated,
            expanded=plan.stats.expanded,
            timing=plan.stats.timing,
        )
        if task.judge_episode is not None and plan.found:
            row["plan_rules"] = task.judge_episode(cloud, plan, None, scene)
        for mode in {"open": ["open"], "closed": ["closed"], "both": ["open", "closed"]}.get(
            job["execute"], []
        ):
            if not plan.found:
                row[f"exec_{mode}"] = False
                continue
            obs, _ = env.reset(seed=job["seed"], options={"scene": scene})
            t0 = time.perf_counter()
            result = execute_plan(
                env,
                plan,
                planner_fn=lambda c: planner.plan(c, rng),
                closed_loop=mode == "closed",
                cloud=cloud,
                max_replans=job["max_replans"],
            )
            row[f"exec_{mode}"] = result.success
            if task.judge_episode is not None:  # the task's extra rules, on the executed steps
                rules = task.judge_episode(cloud, plan, result, scene)
                row[f"exec_{mode}_rules"] = rules
                for name, value in rules.items():
                    if isinstance(value, bool):
                        row[f"exec_{mode}_{name}"] = result.success and value
            row[f"exec_{mode}_reason"] = result.reason
            row[f"exec_{mode}_replans"] = result.n_replans
            row[f"exec_{mode}_step_failures"] = [
                f"{st.object_class}#{st.object_id}:{st.reason}" for st in result.steps if not st.ok
            ]
            row[f"exec_{mode}_s"] = time.perf_counter() - t0
    except Exception as e:  # a benchmark records failures instead of dying on one scene
        row["error"] = f"{type(e).__name__}: {e}"
        row.setdefault("found", False)
    return row


def result_metrics(execute: str, rule_names: list[str] = ()) -> list[str]:
    """The success flags a run reports: found, the executed modes, and each of the task's extra rules
    (`TaskDefinition.judge_episode`) per executed mode."""
    modes = {"open": ["exec_open"], "closed": ["exec_closed"], "both": ["exec_open", "exec_closed"]}
    executed = modes.get(execute, [])
    return ["found", *executed, *(f"{m}_{name}" for name in rule_names for m in executed)]


def write_results(out: Path, rows: list[dict], info: dict, metrics: list[str], header: str) -> None:
    """Write ``rows.json``, ``results.json``, ``results.md`` and ``success_by_length.png``; print the table."""
    agg = aggregate(rows, metrics)
    out.mkdir(parents=True, exist_ok=True)
    (out / "rows.json").write_text(json.dumps(rows, indent=1, default=str))
    (out / "results.json").write_text(json.dumps({"info": info, **agg}, indent=1))
    (out / "results.md").write_text(markdown(agg, metrics, header))
    plot(agg, metrics, out / "success_by_length.png")
    print((out / "results.md").read_text())


def ci95(rates: list[float]) -> tuple[float, float]:
    a = np.asarray(rates, dtype=float)
    return float(a.mean()), float(1.96 * a.std() / np.sqrt(len(a))) if len(a) else 0.0


def aggregate(rows: list[dict], metrics: list[str]) -> dict:
    """Per planner: success mean ± CI over seeds; per planner and optimal length: success and search stats."""
    out: dict = {"by_planner": {}, "by_length": {}}
    by_planner = defaultdict(list)
    for r in rows:
        by_planner[r["planner"]].append(r)
    for name, rs in by_planner.items():
        entry = {}
        for m in metrics:
            per_seed = defaultdict(list)
            for r in rs:
                per_seed[r["seed"]].append(bool(r.get(m, False)))
            mean, ci = ci95([np.mean(v) for v in per_seed.values()])
            entry[m] = {"mean": mean, "ci95": ci, "n_runs": len(rs)}
        out["by_planner"][name] = entry
        lengths = defaultdict(list)
        for r in rs:
            lengths[r.get("plan_length_optimal")].append(r)
        out["by_length"][name] = {}
        for L, lr in sorted(lengths.items(), key=lambda kv: (kv[0] is None, kv[0])):
            ok = [r for r in lr if r.get("found")]
            e = {m: float(np.mean([bool(r.get(m, False)) for r in lr])) for m in metrics}
            e.update(
                n=len(lr),
                planning_s_median=float(np.median([r["planning_s"] for r in ok])) if ok else None,
                planning_s_mean=float(np.mean([r["planning_s"] for r in ok])) if ok else None,
                generated_mean=float(np.mean([r["generated"] for r in ok])) if ok else None,
                expanded_mean=float(np.mean([r["expanded"] for r in ok])) if ok else None,
                path_length_mean=float(np.mean([r["path_length"] for r in ok])) if ok else None,
            )
            out["by_length"][name][str(L)] = e
    return out


def markdown(agg: dict, metrics: list[str], header: str) -> str:
    lines = [header, "", "| planner | " + " | ".join(metrics) + " |", "|---|" + "---|" * len(metrics)]
    for name, e in agg["by_planner"].items():
        cells = [
            f"{100 * e[m]['mean']:.0f} ± {100 * e[m]['ci95']:.0f} % (n={e[m]['n_runs']})" for m in metrics
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "By optimal plan length:", ""]
    cols = metrics + ["median planning s", "mean generated", "mean expanded", "mean path length"]
    lines += ["| planner | length | n | " + " | ".join(cols) + " |", "|---|---|---|" + "---|" * len(cols)]
    for name, by_len in agg["by_length"].items():
        for L, e in by_len.items():

            def f(v, fmt):
                return "–" if v is None else format(v, fmt)

            cells = [f"{100 * e[m]:.0f} %" for m in metrics] + [
                f(e["planning_s_median"], ".2f"),
                f(e["generated_mean"], ".0f"),
                f(e["expanded_mean"], ".0f"),
                f(e["path_length_mean"], ".2f"),
            ]
            lines.append(f"| {name} | {L} | {e['n']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(agg: dict, metrics: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(metrics), figsize=(4.5 * len(metrics), 3.4), squeeze=False)
    for ax, m in zip(axes[0], metrics):
        names = list(agg["by_length"])
        lengths = sorted({L for n in names for L in agg["by_length"][n]})
        w = 0.8 / max(len(names), 1)
        for i, n in enumerate(names):
            vals = [100 * agg["by_length"][n].get(L, {}).get(m, np.nan) for L in lengths]
            ax.bar(np.arange(len(lengths)) + i * w, vals, w, label=n)
        ax.set_xticks(np.arange(len(lengths)) + w * (len(names) - 1) / 2, lengths)
        ax.set_xlabel("optimal plan length")
        ax.set_ylabel(f"{m} (%)")
        ax.set_ylim(0, 105)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m spot_maniskill.benchmark", description=__doc__.splitlines()[0]
    )
    p.add_argument("--env", required=True)
    p.add_argument(
        "--suite",
        nargs="+",
        required=True,
        help="scene folders or files (relative to assets/scenes or paths)",
    )
    p.add_argument("--planners", nargs="+", default=["spot"])
    p.add_argument("--placement", default="learned")
    p.add_argument("--object-suggester", default="learned")
    p.add_argument("--deviation", default="learned")
    add_prior_arguments(p)
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    p.add_argument("--execute", choices=["none", "open", "closed", "both"], default="none")
    p.add_argument("--max-scenes", type=int, default=0, help="per suite folder; 0 = all")
    p.add_argument("--max-replans", type=int, default=DEFAULT_MAX_REPLANS, help="closed loop, per episode")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)

    from spot_maniskill.pipeline import UnknownPlannerError, check_choices
    from spot_maniskill.task import UnknownEnvError, get_task

    try:
        task = get_task(args.env)
        for name in args.planners:
            check_choices(name, args.placement, args.object_suggester, args.deviation)
        off = sorted(disabled_priors(args.no_prior, args.learned_only))
    except (UnknownEnvError, UnknownPlannerError, UnknownPriorError) as e:
        p.error(str(e))
    env_id = task.env_id
    scenes = []
    for folder in args.suite:
        d = Path(folder) if Path(folder).exists() else SCENES_DIR / folder
        if not d.exists():
            p.error(f"no scene folder or file {folder!r} (here or under {SCENES_DIR})")
        files = sorted(d.glob("*.json")) if d.is_dir() else [d]  # a folder or one scene file
        scenes += files[: args.max_scenes] if args.max_scenes else files
    if not scenes:
        p.error("no scene files found")
    jobs = [
        dict(
            env_id=env_id,
            scene=str(s),
            planner=pl,
            seed=seed,
            placement=args.placement,
            object_suggester=args.object_suggester,
            deviation=args.deviation,
            disabled_priors=off,
            execute=args.execute,
            max_replans=args.max_replans,
        )
        for pl in args.planners
        for seed in args.seeds
        for s in scenes
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows = []
    with mp.get_context("spawn").Pool(args.workers) as pool:
        for i, row in enumerate(pool.imap_unordered(run_one, jobs), 1):
            rows.append(row)
            status = "error" if "error" in row else ("found" if row["found"] else "no plan")
            print(
                f"[{i}/{len(jobs)}] {row['planner']} seed {row['seed']} {Path(row['scene']).parent.name}/"
                f"{Path(row['scene']).name}: {status}"
                + "".join(f", {k}={row[k]}" for k in ("exec_open", "exec_closed") if k in row),
                flush=True,
            )
    wall = time.perf_counter() - t0
    metrics = result_metrics(args.execute, list(task.episode_rules))
    info = {
        "env_id": env_id,
        "suites": args.suite,
        "planners": args.planners,
        "placement": args.placement,
        "object_suggester": args.object_suggester,
        "deviation": args.deviation,
        "disabled_priors": off,
        "seeds": args.seeds,
        "execute": args.execute,
        "machine": f"{platform.machine()}, {os.cpu_count()} CPU cores, no GPU",
        "workers": args.workers,
        "wall_s": wall,
    }
    header = (
        f"## {env_id}: {', '.join(args.suite)}\n\nplacement={args.placement}, object suggester="
        f"{args.object_suggester}, deviation={args.deviation}, priors off: {', '.join(off) or 'none'}; "
        f"seeds {args.seeds}; {info['machine']}; "
        f"{args.workers} workers; wall {wall / 60:.1f} min"
    )
    write_results(args.out, rows, info, metrics, header)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
