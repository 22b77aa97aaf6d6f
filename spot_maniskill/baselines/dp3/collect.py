"""Expert demonstrations for DP3: block-stacking piles solved by the motion-planning executor.

Each demonstration starts from a pile configuration drawn by the env's ``piles`` sampler from a seed of
its own (``seed``, ``seed + 1``, ...: far from the shipped suites' seeds, which are the evaluation set) and
is solved to the task's single goal (red on green on blue) by SPOT's executor following the plan that A*
finds with the geometric placement oracle (an optimal symbolic plan; the oracle reads the cloud only).
Every control step is recorded with ManiSkill's `RecordEpisode` (``demos.h5`` + ``demos.json``), and the
recording is converted to point clouds of the blocks by `spot_maniskill.convert` (``--objects-only``,
``num_points`` per step: ``demos.pointcloud.h5``). A demonstration that fails, or whose plan is longer than
the configuration's optimal plan, stays in the recording and is marked so in ``collect.json``; training
reads the successful ones only.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from spot_maniskill.cli import UsageError
from spot_maniskill.scene import Scene

ENV = "SpotBlockStacking-v1"


@dataclass(frozen=True)
class CollectConfig:
    n_demos: int = 23
    """The paper's 23 initial pile configurations."""
    seed: int = 70_000
    num_points: int = 512


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1))
    tmp.replace(path)


def _record(out: Path, config: CollectConfig, progress: bool) -> list[dict]:
    """Solve and record every demonstration (``demos.h5``); one summary per demonstration."""
    from mani_skill.utils.wrappers.record import RecordEpisode
    from tqdm import tqdm

    from spot_maniskill.envs import make_env
    from spot_maniskill.execution.closed_loop import execute_plan
    from spot_maniskill.execution.observe import cheap_steps, render_cloud
    from spot_maniskill.pipeline import build_planner
    from spot_maniskill.recording import label_trajectory

    scenes = draw_scenes(config)
    planner = build_planner(
        ENV, scenes[0][1].goal, "unweighted", placement="oracle", object_suggester="uniform", deviation="none"
    )
    env = make_env(ENV, obs_mode="pointcloud", control_mode="pd_joint_pos")
    env = RecordEpisode(
        env, output_dir=str(out), save_trajectory=True, trajectory_name="demos", save_video=False
    )
    demos = []
    try:
        with cheap_steps(env):
            for i, (seed, scene) in enumerate(tqdm(scenes, desc="collect DP3 demos", disable=not progress)):
                optimal = int(scene.meta["plan_length"])
                env.reset(seed=seed, options={"scene": json.dumps(scene.to_dict())})
                cloud = render_cloud(env)
                rng = np.random.default_rng(seed)
                plan = planner.plan(cloud, rng)
                result = execute_plan(
                    env, plan, planner_fn=lambda c, rng=rng: planner.plan(c, rng), cloud=cloud
                )
                demos.append(
                    {
                        "episode": i,
                        "seed": seed,
                        "piles": scene.meta["piles"],
                        "plan_length_optimal": optimal,
                        "plan_length": len(plan.steps) if plan.found else None,
                        "success": bool(result.success),
                        "env_steps": int(result.env_steps),
                        "used": bool(result.success) and plan.found and len(plan.steps) == optimal,
                    }
                )
    finally:
        env.close()
    label_trajectory(out / "demos.json", stored_obs_mode="state_dict")
    return demos


def draw_scenes(config: CollectConfig) -> list[tuple[int, Scene]]:
    """(seed, scene) of the first ``n_demos`` seeds from ``config.seed`` on whose pile configuration is not
    already the goal."""
    from spot_maniskill.envs import make_env

    env = make_env(ENV, obs_mode="state", render_backend="none", sampler="piles")
    out, seed = [], config.seed
    try:
        while len(out) < config.n_demos:
            env.reset(seed=seed)
            scene = env.unwrapped.episode_scene()
            if scene.meta["plan_length"] > 0:
                out.append(
                    (seed, Scene(scene.env_id, scene.objects, scene.goal, {**scene.meta, "seed": seed}))
                )
            seed += 1
    finally:
        env.close()
    return out


def collect(out: Path, config: CollectConfig = CollectConfig(), progress: bool = True) -> dict:
    """Record ``config.n_demos`` demonstrations into ``out`` and convert them; returns (and writes)
    ``collect.json``. A folder recorded but not converted yet (an interrupted run) is converted only."""
    from spot_maniskill.convert import convert

    out.mkdir(parents=True, exist_ok=True)
    report_path = out / "collect.json"
    report = json.loads(report_path.read_text()) if report_path.is_file() else None
    if report is not None and report["config"] != asdict(config):
        raise UsageError(
            f"--out: {report_path} holds demonstrations collected with {report['config']}, not {asdict(config)}: "
            "give another --out, or the same settings to finish that collection"
        )
    if report is not None and report["dataset"] and (out / report["dataset"]).is_file():
        return report  # collected and converted
    if report is None or not (out / "demos.h5").is_file():
        demos = _record(out, config, progress)
        report = {"env_id": ENV, "config": asdict(config), "demos": demos, "dataset": None}
        report["n_used"] = sum(d["used"] for d in demos)
        report["n_frames_used"] = sum(d["env_steps"] for d in demos if d["used"])
        _write_json(report_path, report)  # recorded: a rerun converts without recording again
    converted = convert(
        out / "demos.h5", "pointcloud", config.num_points, objects_only=True, progress=progress
    )
    report["dataset"] = converted.name
    _write_json(report_path, report)
    return report
