"""Evaluating DP3 on block-stacking scenes, in the benchmark's row format.

Each (scene, seed) is one episode of ``env.step(agent(obs))`` for at most ``max_steps`` control steps,
stopped when the env reports success. A row holds ``exec_closed`` (the env's ``evaluate()`` success: DP3
observes at every prediction, so it is closed loop by nature), ``completion`` (the task completion rate:
the most moves of progress towards the goal reached during the episode, over the scene's optimal plan
length, from the blocks' symbolic state read from the simulator for judging only), the control steps, the
predictions made and the wall time. ``rows.jsonl`` resumes as the benchmark's does; ``results.json``,
``results.md`` and ``success_by_length.png`` come from `spot_maniskill.benchmark.write_results`, with the
completion rates by plan length added to the markdown.
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ENV = "SpotBlockStacking-v1"


@dataclass(frozen=True)
class EvalConfig:
    max_steps: int = 1200
    """Control steps per episode at most (20 Hz: 60 s; the expert needs about 250 per move)."""
    num_points: int = 512
    video_dir: Path | None = None


def run_episode(env, agent, scene, seed: int, config: EvalConfig) -> dict:
    from spot_maniskill.execution.observe import cheap_steps
    from spot_maniskill.tasks.block_stacking.config import goal_stacks
    from spot_maniskill.tasks.block_stacking.samplers import plan_lengths

    base = env.unwrapped
    t0 = time.perf_counter()
    with cheap_steps(env):
        obs, _ = env.reset(seed=seed, options={"scene": scene, "reconfigure": True})
        agent.reset()
        dist = plan_lengths(tuple(tuple(s) for s in goal_stacks(scene.goal, base.cfg.stacks)))
        start = base.symbolic_state()
        optimal = dist[start]
        progress, success, steps = 0, False, 0
        for steps in range(1, config.max_steps + 1):
            obs, _, terminated, truncated, info = env.step(agent(obs))
            if steps % 10 == 0 or bool(info["success"]):
                state = base.symbolic_state()
                if state is not None:
                    progress = max(progress, optimal - dist[state])
            if bool(info["success"]):
                success = True
                break
            if bool(truncated):
                break
    return {
        "plan_length_optimal": scene.meta.get("plan_length", optimal),
        "exec_closed": success,
        "completion": progress / optimal if optimal else 1.0,
        "env_steps": steps,
        "predictions": agent.n_predictions,
        "exec_closed_s": time.perf_counter() - t0,
    }


def evaluate(
    checkpoint: Path,
    suites: list[str],
    seeds: list[int],
    out: Path,
    config: EvalConfig = EvalConfig(),
    progress: bool = True,
) -> dict:
    """Run every (scene, seed) of ``suites`` that ``out/rows.jsonl`` has no row for; write the results."""
    import torch
    from mani_skill.utils.wrappers.record import RecordEpisode
    from tqdm import tqdm

    from spot_maniskill.baselines.dp3.agent import DP3Agent
    from spot_maniskill.baselines.dp3.train import load_policy
    from spot_maniskill.benchmark import append_row, read_rows, scene_key, write_results
    from spot_maniskill.envs import make_env
    from spot_maniskill.scene import Scene
    from spot_maniskill.suites import SCENES_DIR

    policy = load_policy(checkpoint)
    torch.set_num_threads(1)
    files = []
    for s in suites:
        d = Path(s) if Path(s).exists() else SCENES_DIR / s
        files += sorted(d.glob("*.json")) if d.is_dir() else [d]
    if not files:
        raise FileNotFoundError(f"no scene files in {', '.join(suites)}")
    out.mkdir(parents=True, exist_ok=True)
    rows_path = out / "rows.jsonl"
    rows = read_rows(rows_path, repair=True)
    have = {(r["scene"], r["seed"]) for r in rows if "error" not in r}
    todo = [(f, s) for f in files for s in seeds if (scene_key(f), s) not in have]
    video = config.video_dir is not None
    env = make_env(
        ENV, obs_mode="pointcloud", control_mode="pd_joint_pos", render_mode="rgb_array" if video else None
    )
    if video:
        env = RecordEpisode(
            env, output_dir=str(config.video_dir), save_trajectory=False, save_video=True, video_fps=20
        )
    agent = DP3Agent(env, policy, config.num_points)
    t_start = time.perf_counter()
    try:
        with rows_path.open("a") as fh:
            for f, seed in tqdm(todo, desc="evaluate DP3", disable=not progress):
                row = {"scene": scene_key(f), "planner": "dp3", "seed": seed, "placement": None}
                t0 = time.perf_counter()
                try:
                    row.update(run_episode(env, agent, Scene.load(f), seed, config))
                except Exception as e:  # a row, not a crash
                    row["error"] = f"{type(e).__name__}: {e}"
                row["wall_s"] = time.perf_counter() - t0
                row["settings"] = {"checkpoint": str(checkpoint), "max_steps": config.max_steps}
                append_row(fh, row)
                rows.append(row)
    finally:
        env.close()
    covered = [
        r for r in rows if (r["scene"], r["seed"]) in {(scene_key(f), s) for f in files for s in seeds}
    ]
    info = {
        "env_id": ENV,
        "suites": suites,
        "planners": ["dp3"],
        "checkpoint": str(checkpoint),
        "n_parameters": policy.n_parameters(),
        "seeds": seeds,
        "max_steps": config.max_steps,
        "machine": f"{platform.machine()}, {os.cpu_count()} CPU cores, no GPU",
        "wall_s": time.perf_counter() - t_start,
        "n_jobs": len(files) * len(seeds),
        "n_rows": len(covered),
        "completed": len(covered) >= len(files) * len(seeds),
    }
    header = (
        f"## DP3 on {ENV}: {', '.join(suites)}\n\ncheckpoint {checkpoint} ({policy.n_parameters() / 1e6:.1f} M "
        f"parameters); seeds {seeds}; at most {config.max_steps} control steps; {info['machine']}; wall "
        f"{info['wall_s'] / 60:.1f} min\n\n{len(covered)} of {info['n_jobs']} episodes have rows"
    )
    agg = write_results(out, covered, info, ["exec_closed"], header, echo=False)
    completion = completion_by_length(covered)
    md = (
        out / "results.md"
    ).read_text() + "\nTask completion rate (moves of progress over optimal moves):\n\n"
    md += "| length | n | completion |\n|---|---|---|\n"
    md += "".join(f"| {L} | {n} | {100 * c:.0f} % |\n" for L, (n, c) in completion.items())
    (out / "results.md").write_text(md)
    data = json.loads((out / "results.json").read_text())
    data["completion_by_length"] = {str(L): {"n": n, "completion": c} for L, (n, c) in completion.items()}
    (out / "results.json").write_text(json.dumps(data, indent=1, default=str))
    print(md)
    return {**agg, "completion_by_length": completion}


def completion_by_length(rows: list[dict]) -> dict:
    by = defaultdict(list)
    for r in rows:
        if "error" not in r:
            by[r["plan_length_optimal"]].append(r["completion"])
    return {L: (len(v), float(np.mean(v))) for L, v in sorted(by.items())}
