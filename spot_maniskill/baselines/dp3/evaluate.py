"""Evaluating DP3 on block-stacking scenes, in the benchmark's row format.

Each (scene, seed) is one episode of ``env.step(agent(obs))`` for at most ``max_steps_per_move`` control
steps per move of the scene's optimal plan, stopped when the env reports success. A row holds
``exec_closed`` (the env's ``evaluate()`` success: DP3 observes before every prediction, so it is closed
loop by nature), ``exec_closed_completion`` (the task completion rate, `spot_maniskill.completion`, sampled
every 10 control steps), the control steps, the predictions made and the wall time. Episodes run over
worker processes (`spot_maniskill.parallel`); ``rows.jsonl`` resumes as the benchmark's does;
``results.json``, ``results.md`` and ``success_by_length.png`` come from
`spot_maniskill.benchmark.write_results`, as the planners' do.
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

from spot_maniskill.cli import UsageError

ENV = "SpotBlockStacking-v1"


@dataclass(frozen=True)
class EvalConfig:
    max_steps_per_move: int = 300
    """Control steps per episode at most, per move of the optimal plan (20 Hz: 15 s a move; the expert
    takes about 250)."""
    num_points: int = 512
    video_dir: Path | None = None
    """Write an mp4 of every episode here (the env renders a frame per step: slower)."""


def run_episode(env, agent, scene, seed: int, config: EvalConfig) -> dict:
    """One episode of ``agent`` from ``scene``; the row's result fields."""
    from spot_maniskill.completion import TaskCompletion
    from spot_maniskill.execution.observe import cheap_steps

    t0 = time.perf_counter()
    with cheap_steps(env):
        obs, _ = env.reset(seed=seed, options={"scene": scene, "reconfigure": True})
        agent.reset()
        completion = TaskCompletion(env)
        success, steps = False, 0
        n0 = agent.n_predictions
        for steps in range(1, config.max_steps_per_move * max(completion.required, 1) + 1):
            obs, _, _, truncated, info = env.step(agent(obs))
            done = bool(info["success"])
            if steps % 10 == 0 or done:
                completion.update()
            if done:
                success = True
                break
            if bool(truncated):
                break
    return {
        "plan_length_optimal": scene.meta.get("plan_length", completion.required),
        "exec_closed": success,
        "exec_closed_completion": completion.rate,
        "env_steps": steps,
        "predictions": agent.n_predictions - n0,
        "exec_closed_s": time.perf_counter() - t0,
    }


_POLICIES: dict[str, object] = {}


def run_job(job: dict) -> dict:
    """One (scene, seed) episode in this worker's env, the policy loaded once per worker; its row."""
    import torch
    from mani_skill.utils.wrappers.record import RecordEpisode

    from spot_maniskill.baselines.dp3.agent import DP3Agent
    from spot_maniskill.baselines.dp3.train import load_policy
    from spot_maniskill.envs import make_env, worker_env
    from spot_maniskill.scene import Scene

    torch.set_num_threads(1)
    config: EvalConfig = job["config"]
    row = {"scene": job["key"], "planner": "dp3", "seed": job["seed"], "placement": None}
    t0 = time.perf_counter()
    env = None
    try:
        if job["checkpoint"] not in _POLICIES:
            _POLICIES[job["checkpoint"]] = load_policy(Path(job["checkpoint"]))
        if config.video_dir is None:
            env = worker_env(ENV, obs_mode="pointcloud", control_mode="pd_joint_pos")
        else:  # a recorder of its own for each episode's video
            env = make_env(ENV, obs_mode="pointcloud", control_mode="pd_joint_pos", render_mode="rgb_array")
            env = RecordEpisode(
                env, output_dir=str(config.video_dir), save_trajectory=False, save_video=True, video_fps=20
            )
        agent = DP3Agent(env, _POLICIES[job["checkpoint"]], config.num_points, seed=job["seed"])
        scene = Scene.from_dict(job["scene_data"], source=job["key"])
        row.update(run_episode(env, agent, scene, job["seed"], config))
        if config.video_dir is not None:
            env.flush_video(name=f"{Path(job['key']).parent.name}_{Path(job['key']).stem}_seed{job['seed']}")
    except Exception as e:  # noqa: BLE001 - a row, not a crash
        row["error"] = f"{type(e).__name__}: {e}"
    finally:
        if env is not None and config.video_dir is not None:
            env.close()
    row["wall_s"] = time.perf_counter() - t0
    return row


def scene_files(suites: list[str]) -> list[Path]:
    from spot_maniskill.suites import suite_files

    try:
        return suite_files(suites)
    except FileNotFoundError as e:
        raise UsageError(f"--suite: {e}") from None


def evaluate(
    checkpoint: Path,
    suites: list[str],
    seeds: list[int],
    out: Path,
    config: EvalConfig = EvalConfig(),
    parallel=None,
    progress: bool = True,
) -> dict:
    """Run every (scene, seed) of ``suites`` that ``out/rows.jsonl`` has no row for, over the workers of
    ``parallel`` (a `ParallelConfig`; default one), and write the results of all of them."""
    from spot_maniskill.baselines.dp3.train import load_policy
    from spot_maniskill.benchmark import append_row, portable_path, read_rows, scene_key, write_results
    from spot_maniskill.parallel import ParallelConfig, progress_bar, run_parallel

    policy = load_policy(checkpoint)  # a missing one fails here, naming the command that trains it
    files = scene_files(suites)
    wanted = [(scene_key(f), s) for f in files for s in seeds]
    out.mkdir(parents=True, exist_ok=True)
    rows_path = out / "rows.jsonl"
    rows = read_rows(rows_path, repair=True)
    have = {(r["scene"], r["seed"]) for r in rows if "error" not in r}
    jobs = [
        {
            "key": k,
            "scene_data": json.loads(f.read_text()),
            "seed": s,
            "checkpoint": str(checkpoint),
            "config": config,
        }
        for f in files
        for k, s in ((scene_key(f), s) for s in seeds)
        if (k, s) not in have
    ]
    parallel = parallel or ParallelConfig(workers=1)
    settings = {"checkpoint": portable_path(checkpoint), "max_steps_per_move": config.max_steps_per_move}
    t_start = time.perf_counter()
    with rows_path.open("a") as fh, progress_bar(len(jobs), "evaluate DP3", disable=not progress) as bar:
        for r in run_parallel(run_job, jobs, parallel):
            job = jobs[r.index]
            row = r.value if r.error is None else {"scene": job["key"], "planner": "dp3", "seed": job["seed"]}
            if r.error is not None:
                row["error"] = r.error
            row["settings"] = settings
            append_row(fh, row)
            rows.append(row)
            bar.update()
    latest = {(r["scene"], r["seed"]): r for r in rows}  # a retried error row is replaced by its rerun
    covered = [latest[k] for k in wanted if k in latest]
    machine = f"{platform.machine()}, {os.cpu_count()} CPU cores, no GPU"
    info = {
        "env_id": ENV,
        "suites": suites,
        "planners": ["dp3"],
        "checkpoint": settings["checkpoint"],
        "n_parameters": policy.n_parameters(),
        "seeds": seeds,
        "max_steps_per_move": config.max_steps_per_move,
        "machine": machine,
        "workers": parallel.workers,
        "wall_s": time.perf_counter() - t_start,
        "n_jobs": len(wanted),
        "n_rows": len(covered),
        "completed": len(covered) == len(wanted),
    }
    header = (
        f"## DP3 on {ENV}: {', '.join(suites)}\n\ncheckpoint {settings['checkpoint']} ({policy.n_parameters() / 1e6:.1f} M "
        f"parameters); seeds {seeds}; at most {config.max_steps_per_move} control steps per optimal move; "
        f"{machine}; {parallel.workers} workers; wall {info['wall_s'] / 60:.1f} min (this invocation)\n\n"
        f"{len(covered)} of {len(wanted)} episodes have rows"
    )
    return write_results(out, covered, info, ["exec_closed"], header, echo=progress)
