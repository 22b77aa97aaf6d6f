"""`python -m spot_maniskill.benchmark`: plan (and execute) scene suites over planners and seeds.

    python -m spot_maniskill.benchmark --env SpotBlockStacking \
        --suite block_stacking/len2 block_stacking/len3 block_stacking/len4 \
        --planners spot beam --seeds 0 1 2 3 4 --execute closed --workers 2 --out benchmarks/results/blocks

Every (scene, planner, seed) runs in a worker (one env per worker process; ``--backend ray``: one Ray
actor per worker, on a cluster, see `spot_maniskill.parallel`): reset to the scene in a freshly built
simulator scene (no row depends on what its worker ran before), render the segmented cloud, plan, and
optionally execute the plan with the Panda (``--execute open``, ``closed`` or ``both``: open and closed
loop from the same initial state).

Each finished row is appended to ``<out>/rows.jsonl`` as it completes (one JSON object a line, flushed), the
one source of rows: ``results.json`` (aggregates), ``results.md`` and ``success_by_length.png`` are derived
from it and rewritten atomically as the run goes, stating how many of the run's jobs they cover and whether
the run completed. Success per planner is the mean ± 95 % CI over seeds (1.96 σ/√n, σ the population std of
the per-seed rates, as the paper), then success by optimal plan length, and search time / generated /
expanded nodes by plan length. A job that raised is an error row: reported (count and first message),
excluded from the rates, and the command exits 1.

Re-running into the same ``--out`` resumes: a (scene, planner, seed) that already has a row is skipped (an
error row is retried). Every row stores the run's settings (env, placement, object suggester, deviation,
disabled priors, execute, max replans); a folder holding rows of other settings is refused. Everything the
run needs (``--out`` writable, names, scene files of ``--env``, checkpoints) is checked before the first job
(exit 2).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import signal
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import numpy as np

from spot_maniskill.cli import (
    EXIT_CODES,
    add_models_argument,
    add_reachability_argument,
    add_verify_argument,
    apply_verify_argument,
    nonnegative_int,
    run_cli,
)
from spot_maniskill.execution.closed_loop import DEFAULT_MAX_REPLANS
from spot_maniskill.parallel import add_parallel_arguments, config_from_args, progress_bar, run_parallel
from spot_maniskill.priors import UnknownPriorError, add_prior_arguments, disabled_priors
from spot_maniskill.suites import SCENES_DIR, parse_kwarg, suite_files

ROWS = "rows.jsonl"
SETTINGS = (
    "env_id",
    "models",
    "placement",
    "object_suggester",
    "deviation",
    "disabled_priors",
    "execute",
    "max_replans",
    "reachability",
    "env_kwargs",
)
"""The run settings every row stores (``row["settings"]``): rows of one folder must agree on them."""
SETTING_DEFAULTS = {"models": "sim", "reachability": False, "env_kwargs": {}}
"""What a row written before a setting existed ran with."""


class SetupError(ValueError):
    """The run cannot start: a scene file, a scene of another env, a planner or a checkpoint."""


def portable_path(path: str | Path) -> str:
    """How result files name a file: relative to the working directory when it lies under it (the
    checkout's own files, so results do not name this machine's paths), else absolute."""
    p, cwd = Path(path).resolve(), Path.cwd().resolve()
    return str(p.relative_to(cwd)) if p.is_relative_to(cwd) else str(p)


def scene_key(path: str | Path) -> str:
    """How rows name a scene: its path under ``assets/scenes`` when it lies there, else `portable_path`."""
    p, root = Path(path).resolve(), SCENES_DIR.resolve()
    return str(p.relative_to(root)) if p.is_relative_to(root) else portable_path(p)


def reachability_checked(task, execute: str, disabled: bool) -> bool:
    """Whether the runs' plans pass the robot's reachability check (`pipeline.with_reachability`): plans
    that are executed, of a task that checks it, unless ``--no-reachability``."""
    return execute != "none" and task.checks_reachability and not disabled


def row_key(row: dict) -> tuple:
    """What a row (or job) is for: (scene, planner, seed); with the folder's settings, its resume key."""
    return (row["scene"], row["planner"], row["seed"])


def plan_fields(plan, seconds: float) -> dict:
    """A row's planning fields: found, path length, wall seconds, node counts, stop reason, time split."""
    s = plan.stats
    return {
        "found": plan.found,
        "path_length": len(plan.steps) if plan.found else None,
        "planning_s": seconds,
        "generated": s.generated,
        "expanded": s.expanded,
        "reason": s.reason,
        "timing": s.timing,
        "unreachable_goals": s.unreachable_goals,
    }


def step_outcome(step, pose: list[float]) -> dict:
    """One executed step (a `StepResult`) for a benchmark row: what the executor reported and, from the
    moved object's simulator ``pose`` after it (xyz + wxyz; for classifying failures afterwards, never shown
    to the planner), where that object is: its position, its tilt from upright and its horizontal distance
    from the robot's base."""
    from spot_maniskill.robot import PANDA_BASE

    x, y, z, qw, qx, qy, qz = pose
    up = float(np.clip(1.0 - 2.0 * (qx * qx + qy * qy), -1.0, 1.0))  # the body z axis's world z component
    out = {
        "object": f"{step.object_class}#{step.object_id}",
        "reason": step.reason,
        "phase": step.phase,
        "candidates_tried": step.candidates_tried,
        "placement_error_m": None if step.placement_error is None else round(step.placement_error, 4),
        "xyz": [round(v, 4) for v in (x, y, z)],
        "tilt_deg": round(float(np.degrees(np.arccos(up))), 1),
        "base_distance_m": round(float(np.hypot(x - PANDA_BASE[0], y - PANDA_BASE[1])), 3),
    }
    failed = (step.grasp or {}).get("failed_segments")
    if failed:
        out["failed_segments"] = {name: failed.count(name) for name in sorted(set(failed))}
    return out


def env_kwargs_problem(env_id: str, env_kwargs: dict) -> str | None:
    """Why the env cannot be made with ``env_kwargs`` (made once here, before any job), or None."""
    if not env_kwargs:
        return None
    from spot_maniskill.envs import make_env

    try:
        make_env(env_id, obs_mode="state", render_backend="none", **env_kwargs).close()
    except Exception as e:  # noqa: BLE001 - the env's own message names the kwarg
        return f"{env_id} cannot be made with {env_kwargs} ({type(e).__name__}: {e})"
    return None


def run_one(job: dict) -> dict:
    """Plan (and execute) one scene with one planner and seed; never raises (errors become rows)."""
    import torch

    torch.set_num_threads(1)
    from spot_maniskill.completion import TaskCompletion
    from spot_maniskill.envs import worker_env
    from spot_maniskill.execution.closed_loop import execute_plan
    from spot_maniskill.observation import observe, require_visible
    from spot_maniskill.pipeline import build_planner, with_reachability
    from spot_maniskill.scene import Scene
    from spot_maniskill.task import get_task

    row = {"scene": job["scene_key"], **{k: job[k] for k in ("planner", "seed", "placement")}}
    t_job = time.perf_counter()
    try:
        scene = Scene.from_dict(job["scene_data"], source=job["scene_key"])  # no path: any node runs it
        row["plan_length_optimal"] = scene.meta.get("plan_length")
        task = get_task(job["env_id"])
        env = worker_env(job["env_id"], control_mode="pd_joint_pos", **job["env_kwargs"])
        # a freshly built simulator scene for every reset: a row must not depend on what the worker ran
        # before it (contact caches of an old scene change a grasp's outcome), so that rows are the same
        # for any worker count or backend
        reset = dict(seed=job["seed"], options={"scene": scene, "reconfigure": True})
        obs, _ = env.reset(**reset)
        cloud = observe(env, obs)
        require_visible(env, cloud)
        planner = build_planner(
            task.env_id,
            scene.goal,
            job["planner"],
            job["placement"],
            job["object_suggester"],
            job["deviation"],
            disabled_priors=job["disabled_priors"],
            models=job["models"],
        )
        with_reachability(planner, env, job["reachability"])
        rng = np.random.default_rng(job["seed"])
        t0 = time.perf_counter()
        plan = planner.plan(cloud, rng)
        row.update(plan_fields(plan, time.perf_counter() - t0))
        if task.judge_episode is not None and plan.found:
            row["plan_rules"] = task.judge_episode(cloud, plan, None, scene)
        for mode in {"open": ["open"], "closed": ["closed"], "both": ["open", "closed"]}.get(
            job["execute"], []
        ):
            if not plan.found:
                row[f"exec_{mode}"] = False
                if hasattr(env.unwrapped, "moves_to_goal"):
                    row[f"exec_{mode}_completion"] = 0.0  # nothing executed: no move made
                continue
            obs, _ = env.reset(**reset)
            completion = TaskCompletion.of(env)
            poses: list[list] = []  # the objects' poses as each step starts: those after the step before

            def before_step(plan, k, index, poses=poses):
                poses.append(env.unwrapped.object_poses()[0].tolist())

            t0 = time.perf_counter()
            result = execute_plan(
                env,
                plan,
                planner_fn=lambda c: planner.plan(c, rng),
                closed_loop=mode == "closed",
                cloud=cloud,
                max_replans=job["max_replans"],
                after_step=None if completion is None else completion.update,
                before_step=before_step,
            )
            poses.append(env.unwrapped.object_poses()[0].tolist())  # after the last step, at rest
            row[f"exec_{mode}"] = result.success
            if completion is not None:
                completion.update()
                row[f"exec_{mode}_completion"] = completion.rate
            if task.judge_episode is not None:  # the task's extra rules, on the executed steps
                rules = task.judge_episode(cloud, plan, result, scene)
                row[f"exec_{mode}_rules"] = rules
                for name, value in rules.items():
                    if isinstance(value, bool):
                        row[f"exec_{mode}_{name}"] = result.success and value
            row[f"exec_{mode}_reason"] = result.reason
            row[f"exec_{mode}_evaluation"] = result.evaluation  # the env's flags: why a finished plan failed
            row[f"exec_{mode}_replans"] = result.n_replans
            row[f"exec_{mode}_step_failures"] = [
                f"{st.object_class}#{st.object_id}:{st.reason}" for st in result.steps if not st.ok
            ]
            row[f"exec_{mode}_steps"] = [
                step_outcome(st, poses[i + 1][st.object_id]) for i, st in enumerate(result.steps)
            ]
            row[f"exec_{mode}_s"] = time.perf_counter() - t0
    except Exception as e:  # a benchmark records failures instead of dying on one scene
        row["error"] = f"{type(e).__name__}: {e}"
        row.setdefault("found", False)
    row["wall_s"] = time.perf_counter() - t_job  # the whole job, a worker's first also making its env
    return row


def error_row(job: dict, message: str) -> dict:
    """The row of a job that produced none (its worker crashed, was lost or timed out): an error row,
    retried when the run is resumed."""
    return {
        "scene": job["scene_key"],
        **{k: job[k] for k in ("planner", "seed", "placement")},
        "found": False,
        "error": message,
    }


def result_metrics(execute: str, rule_names: list[str] = ()) -> list[str]:
    """The success flags a run reports: found, the executed modes, and each of the task's extra rules
    (`TaskDefinition.judge_episode`) per executed mode."""
    modes = {"open": ["exec_open"], "closed": ["exec_closed"], "both": ["exec_open", "exec_closed"]}
    executed = modes.get(execute, [])
    return ["found", *executed, *(f"{m}_{name}" for name in rule_names for m in executed)]


def read_rows(path: Path, repair: bool = False) -> list[dict]:
    """The rows of a ``rows.jsonl``, in file order ([] when there is none). A last line without its newline
    (a run killed while writing it) is ignored, and with ``repair`` cut off the file so appends stay
    line-aligned; any other line that is not JSON raises ValueError."""
    if not path.exists():
        return []
    data = path.read_bytes()
    rows, end = [], 0
    for n, line in enumerate(data.splitlines(keepends=True), 1):
        if not line.endswith(b"\n"):
            break
        end += len(line)
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as e:
                raise ValueError(f"{path}, line {n}: not a JSON row ({e})") from e
    if end < len(data):
        print(f"{path}: ignoring a torn last line ({len(data) - end} bytes, a run killed while writing it)")
        if repair:
            with open(path, "r+b") as f:
                f.truncate(end)
    return rows


def append_row(f, row: dict) -> None:
    """Append one row to an open ``rows.jsonl`` and push it to the disk."""
    f.write(json.dumps(row, default=str) + "\n")
    f.flush()
    os.fsync(f.fileno())


def grid_output(
    parser: argparse.ArgumentParser, out: Path, variants: list[str], parse_variant: Callable[[str], dict]
) -> Path:
    """``out`` made as a results folder once every variant name parses (``parse_variant`` raises ValueError
    naming the flag); otherwise the parser's error (exit 2), as when ``out`` is a file."""
    for v in variants:
        try:
            parse_variant(v)
        except ValueError as e:
            parser.error(str(e))
    if out.exists() and not out.is_dir():
        parser.error(f"--out {out} is a file, not a folder")
    out.mkdir(parents=True, exist_ok=True)
    return out


def write_grid_results(out: Path, table: dict, text: str, n_rows: int) -> None:
    """``results.json`` (the table and the row count) and ``results.md`` (``text``) in ``out``; ``text`` is
    printed too."""
    (out / "results.json").write_text(json.dumps({"table": table, "rows": n_rows}, indent=1))
    (out / "results.md").write_text(text)
    print(text)


def run_serially(
    rows_path: Path, jobs: list[tuple], key: Callable[[dict], tuple], run: Callable[..., dict], desc: str
) -> list[dict]:
    """Every row of ``rows_path`` after running ``run(*job)`` in this process for each of ``jobs`` that has
    no row there yet (``key(row)`` is the job a row is for), each row appended as it finishes: a stopped
    run resumes where it stopped."""
    from tqdm import tqdm

    rows = read_rows(rows_path, repair=True)
    done = {key(r) for r in rows}
    with rows_path.open("a") as f:
        for job in tqdm([j for j in jobs if j not in done], desc=desc, file=sys.stderr):
            row = run(*job)
            rows.append(row)
            append_row(f, row)
    return rows


def settings_conflict(rows: list[dict], settings: dict, where: Path) -> str | None:
    """Why ``rows`` (of the folder ``where``) cannot be continued with ``settings``, or None."""
    for n, r in enumerate(rows, 1):
        theirs = r.get("settings") or {}
        diff = [
            f"{k} {theirs.get(k, SETTING_DEFAULTS.get(k))!r} there, {settings[k]!r} now"
            for k in SETTINGS
            if theirs.get(k, SETTING_DEFAULTS.get(k)) != settings[k]
        ]
        if diff:
            return (
                f"{where / ROWS} holds rows of other settings (line {n}: {'; '.join(diff)}); "
                "give another --out, or the same settings to resume that run"
            )
    return None


def latest_rows(rows: list[dict], keys: list[tuple] | None = None) -> list[dict]:
    """One row per (scene, planner, seed): the last one without an error, else the last error row; in the
    order of ``keys`` (only those) or of first appearance."""
    best: dict = {}
    for r in rows:
        k = row_key(r)
        if "error" not in r or k not in best or "error" in best[k]:
            best[k] = r
    return [best[k] for k in (keys if keys is not None else best) if k in best]


def check_out(out: Path) -> str | None:
    """Why ``--out`` cannot take the results (not a directory, cannot be created, not writable), or None;
    creates it."""
    if out.exists() and not out.is_dir():
        return f"--out {out}: exists and is not a directory"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return f"--out {out}: cannot create it ({e.strerror or e})"
    try:
        fd, tmp = tempfile.mkstemp(dir=out, prefix=".write_check")
        os.close(fd)
        os.unlink(tmp)
        if (out / ROWS).exists():
            open(out / ROWS, "a").close()
    except OSError as e:
        return f"--out {out}: not writable ({e.strerror or e})"
    return None


def check_setup(
    env_id: str,
    scene_files: list[Path],
    planners: list[str],
    placement: str,
    object_suggester: str,
    deviation: str,
    disabled: list[str],
    models: str = "sim",
) -> None:
    """Raise `SetupError` unless every scene file loads and is for ``env_id`` and every planner builds (names,
    priors, checkpoints present and loadable): each distinct planner is built once, here."""
    from spot_maniskill.learning.checkpoints import CheckpointError
    from spot_maniskill.pipeline import UnknownPlannerError, build_planner
    from spot_maniskill.priors import UnknownPriorError
    from spot_maniskill.scene import Scene, SceneError

    bad, goal = [], None
    for f in scene_files:
        try:
            scene = Scene.load(f)
        except SceneError as e:
            bad.append(str(e))
            continue
        if scene.env_id != env_id:
            bad.append(f"{f}: scene is for {scene.env_id!r}, not {env_id!r}")
        elif goal is None:
            goal = scene.goal
    if bad:
        raise SetupError(f"{len(bad)} of {len(scene_files)} scene files cannot run; first: {bad[0]}")
    for name in dict.fromkeys(planners):
        try:
            build_planner(
                env_id,
                goal,
                name,
                placement,
                object_suggester,
                deviation,
                disabled_priors=disabled,
                models=models,
            )
        except (CheckpointError, UnknownPlannerError, UnknownPriorError) as e:
            raise SetupError(f"planner {name!r}: {e}") from e


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_results(
    out: Path,
    rows: list[dict],
    info: dict,
    metrics: list[str],
    header: str,
    pictures: bool = True,
    echo: bool = True,
) -> dict:
    """Write ``results.json``, ``results.md`` and (``pictures``) ``success_by_length.png`` from ``rows``, each
    atomically (temp file + `os.replace`); print the table (``echo``). Returns the aggregates."""
    agg = aggregate(rows, metrics)
    out.mkdir(parents=True, exist_ok=True)
    _write_atomic(out / "results.json", json.dumps({"info": info, **agg}, indent=1, default=str))
    md = markdown(agg, metrics, header)
    _write_atomic(out / "results.md", md)
    if pictures:
        tmp = out / f".success_by_length.{os.getpid()}.tmp"
        plot(agg, metrics, tmp)
        os.replace(tmp, out / "success_by_length.png")
    if echo:
        print(md)
    return agg


def ci95(rates: list[float]) -> tuple[float, float]:
    a = np.asarray(rates, dtype=float)
    return float(a.mean()), float(1.96 * a.std() / np.sqrt(len(a))) if len(a) else 0.0


def aggregate(rows: list[dict], metrics: list[str]) -> dict:
    """Per planner: success mean ± CI over seeds; per planner and optimal length: success and search stats."""
    errors = [r for r in rows if "error" in r]  # setup or code failures, not the planner's: not in the rates
    out: dict = {
        "errors": {
            "n": len(errors),
            "first": errors[0]["error"] if errors else None,
            "by_planner": {
                p: sum(r["planner"] == p for r in errors) for p in dict.fromkeys(r["planner"] for r in errors)
            },
        },
        "by_planner": {},
        "by_length": {},
    }
    by_planner = defaultdict(list)
    for r in rows:
        if "error" not in r:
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
            for m in metrics:  # the task completion rate, where the env measures it (`TaskCompletion`)
                rates = [r[f"{m}_completion"] for r in lr if f"{m}_completion" in r]
                if rates:
                    e[f"{m}_completion"] = float(np.mean(rates))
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
    lines = [header, ""]
    if agg.get("errors", {}).get("n"):
        e = agg["errors"]
        per = ", ".join(f"{p} {n}" for p, n in e["by_planner"].items())
        lines += [
            f"**{e['n']} error rows** ({per}), excluded from the rates below; first: `{e['first']}`",
            "",
        ]
    lines += ["| planner | " + " | ".join(metrics) + " |", "|---|" + "---|" * len(metrics)]
    for name, e in agg["by_planner"].items():
        cells = [
            f"{100 * e[m]['mean']:.0f} ± {100 * e[m]['ci95']:.0f} % (n={e[m]['n_runs']})" for m in metrics
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "By optimal plan length:", ""]
    rated = completion_metrics(agg, metrics)
    cols = metrics + rated + ["median planning s", "mean generated", "mean expanded", "mean path length"]
    lines += ["| planner | length | n | " + " | ".join(cols) + " |", "|---|---|---|" + "---|" * len(cols)]
    for name, by_len in agg["by_length"].items():
        for L, e in by_len.items():

            def f(v, fmt):
                return "–" if v is None else format(v, fmt)

            cells = (
                [f"{100 * e[m]:.0f} %" for m in metrics]
                + ["–" if m not in e else f"{100 * e[m]:.0f} %" for m in rated]
                + [
                    f(e["planning_s_median"], ".2f"),
                    f(e["generated_mean"], ".0f"),
                    f(e["expanded_mean"], ".0f"),
                    f(e["path_length_mean"], ".2f"),
                ]
            )
            lines.append(f"| {name} | {L} | {e['n']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def completion_metrics(agg: dict, metrics: list[str]) -> list[str]:
    """``<metric>_completion`` for each executed metric whose rows carry the task completion rate."""
    return [
        f"{m}_completion"
        for m in metrics
        if any(f"{m}_completion" in e for b in agg["by_length"].values() for e in b.values())
    ]


def plot(agg: dict, metrics: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = metrics + completion_metrics(agg, metrics)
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
    if agg["by_length"]:
        axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m spot_maniskill.benchmark", description=__doc__.splitlines()[0], epilog=EXIT_CODES
    )
    p.add_argument("--env", required=True)
    p.add_argument(
        "--suite",
        nargs="+",
        required=True,
        help="scene files or folders (searched recursively), as paths or relative to the shipped scenes (assets/scenes)",
    )
    p.add_argument("--planners", nargs="+", default=["spot"])
    add_models_argument(p)
    p.add_argument("--placement", default="learned")
    p.add_argument("--object-suggester", default="learned")
    p.add_argument("--deviation", default="learned")
    add_prior_arguments(p)
    add_reachability_argument(p)
    add_verify_argument(p)
    p.add_argument("--seeds", nargs="+", type=nonnegative_int, default=[0, 1, 2, 3, 4])
    p.add_argument("--execute", choices=["none", "open", "closed", "both"], default="none")
    p.add_argument("--max-scenes", type=nonnegative_int, default=0, help="per folder of scene files; 0 = all")
    p.add_argument(
        "--kwarg",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="env kwarg (JSON value) for every episode, e.g. "
        'sim_config=\'{"scene_config": {"contact_offset": 0.02}}\' (repeatable)',
    )
    p.add_argument(
        "--max-replans", type=nonnegative_int, default=DEFAULT_MAX_REPLANS, help="closed loop, per episode"
    )
    add_parallel_arguments(p)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    return run_cli(lambda: _benchmark(p, args), args.out)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


@contextlib.contextmanager
def _stop_on_signals():
    """SIGINT and SIGTERM both stop the run with its aggregates written, also when it was started in the
    background (where a shell starts it with SIGINT ignored); the caller's handlers come back after."""
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


def _benchmark(p: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    with _stop_on_signals():
        return _run_benchmark(p, args)


def _run_benchmark(p: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    apply_verify_argument(args)
    parallel = config_from_args(p, args)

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
    try:
        files = suite_files(args.suite, args.max_scenes)
    except FileNotFoundError as e:
        p.error(f"--suite: {e}")
    scenes: dict[str, Path] = {}  # by scene_key: a scene named twice runs once
    for f in files:
        scenes.setdefault(scene_key(f), f)
    env_kwargs = dict(map(parse_kwarg, args.kwarg))
    if problem := env_kwargs_problem(env_id, env_kwargs):
        p.error(f"--kwarg: {problem}")
    if problem := check_out(args.out):
        p.error(problem)
    settings = dict(
        env_id=env_id,
        models=args.models,
        placement=args.placement,
        object_suggester=args.object_suggester,
        deviation=args.deviation,
        disabled_priors=off,
        execute=args.execute,
        max_replans=args.max_replans,
        reachability=reachability_checked(task, args.execute, args.no_reachability),
        env_kwargs=env_kwargs,
    )
    rows_path = args.out / ROWS
    try:
        rows = read_rows(rows_path, repair=True)
    except ValueError as e:
        p.error(str(e))
    if problem := settings_conflict(rows, settings, args.out):
        p.error(problem)
    planners, seeds = list(dict.fromkeys(args.planners)), list(dict.fromkeys(args.seeds))
    try:
        check_setup(
            env_id,
            list(scenes.values()),
            planners,
            args.placement,
            args.object_suggester,
            args.deviation,
            off,
            args.models,
        )
    except SetupError as e:
        p.error(str(e))

    scene_data = {key: json.loads(f.read_text()) for key, f in scenes.items()}
    jobs = [
        dict(scene_key=key, scene_data=scene_data[key], planner=pl, seed=seed, **settings)
        for pl in planners
        for seed in seeds
        for key in scenes
    ]
    keys = [(j["scene_key"], j["planner"], j["seed"]) for j in jobs]  # row_key of their rows
    have = {row_key(r): "error" in r for r in latest_rows(rows, keys)}  # key -> only an error row so far
    todo = [j for j, k in zip(jobs, keys) if have.get(k, True)]
    skipped, retried = len(jobs) - len(todo), sum(have.values())
    others = len(latest_rows(rows)) - len(have)
    if rows:
        print(
            f"{rows_path}: resuming; skipping {skipped} of {len(jobs)} jobs that have rows, running {len(todo)}"
            + (f" ({retried} retry an error row)" if retried else "")
            + (
                f"; it also holds rows of {others} other scene/planner/seed jobs, not in these results"
                if others
                else ""
            ),
            flush=True,
        )
    elif (args.out / "rows.json").exists():
        print(f"{args.out / 'rows.json'} is from an older run and is not read; the results come from {ROWS}")

    metrics = result_metrics(args.execute, list(task.episode_rules))
    machine = f"{platform.machine()}, {os.cpu_count()} CPU cores, no GPU"
    t0 = time.perf_counter()

    def summarize(final: bool) -> dict:
        covered = latest_rows(rows, keys)
        n_err = sum("error" in r for r in covered)
        done = len(covered) == len(jobs)
        wall = time.perf_counter() - t0
        info = {
            "env_id": env_id,
            "suites": args.suite,
            "planners": planners,
            "models": args.models,
            "placement": args.placement,
            "object_suggester": args.object_suggester,
            "deviation": args.deviation,
            "disabled_priors": off,
            "seeds": seeds,
            "execute": args.execute,
            "max_replans": args.max_replans,
            "reachability": settings["reachability"],
            "env_kwargs": env_kwargs,
            "machine": machine,
            "workers": args.workers,
            "backend": args.backend,
            "wall_s": wall,
            "n_jobs": len(jobs),
            "n_rows": len(covered),
            "n_rows_resumed": skipped,
            "n_error_rows": n_err,
            "completed": done,
        }
        header = (
            f"## {env_id}: {', '.join(args.suite)}\n\nmodels={args.models}, placement={args.placement}, object suggester="
            f"{args.object_suggester}, deviation={args.deviation}, priors off: {', '.join(off) or 'none'}; "
            + f"reachability check {'on' if settings['reachability'] else 'off'}; "
            + (f"env kwargs {json.dumps(env_kwargs)}; " if env_kwargs else "")
            + f"seeds {seeds}; {machine}; {args.workers} workers ({args.backend}); wall {wall / 60:.1f} min"
            + (f" (this invocation; {skipped} rows from earlier runs into this folder)" if skipped else "")
            + f"\n\n{len(covered)} of {len(jobs)} jobs have rows ({n_err} error rows): "
            + ("run complete" if done else "**run incomplete**: re-run the same command to finish it")
        )
        return write_results(args.out, covered, info, metrics, header, pictures=final, echo=final)

    summarize(final=False)  # a killed run's results.json says so, never an older run's
    try:
        if todo:
            with open(rows_path, "a") as f, progress_bar(len(todo), env_id) as bar:
                n_failed = n_errors = 0
                for i, r in enumerate(run_parallel(run_one, todo, parallel), 1):
                    row = r.value if r.error is None else error_row(todo[r.index], r.error)
                    row["settings"] = settings
                    append_row(f, row)
                    rows.append(row)
                    n_errors += "error" in row
                    n_failed += not all(row.get(m, False) for m in metrics)
                    status = (
                        f"error: {row['error']}"
                        if "error" in row
                        else ("found" if row["found"] else "no plan")
                    )
                    bar.write(
                        f"[{i}/{len(todo)}] {row['planner']} seed {row['seed']} {Path(row['scene']).parent.name}/"
                        f"{Path(row['scene']).name}: {status}"
                        + "".join(f", {k}={row[k]}" for k in ("exec_open", "exec_closed") if k in row)
                    )
                    bar.set_postfix(failed=n_failed, errors=n_errors, refresh=False)
                    bar.update()
                    summarize(final=False)
    except KeyboardInterrupt:
        summarize(final=True)
        print(
            f"interrupted: the finished rows are in {rows_path}; re-run the same command to resume",
            flush=True,
        )
        return 130
    except BaseException:
        summarize(final=True)  # the aggregates of what finished, marked incomplete
        raise
    agg = summarize(final=True)
    if agg["errors"]["n"]:
        print(f"{agg['errors']['n']} jobs raised (error rows, first: {agg['errors']['first']}); exit 1")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
