"""`python -m spot_maniskill.run`: observe, plan with SPOT, execute with the Panda, record a video.

    python -m spot_maniskill.run --env SpotBlockStacking --seed 0
    python -m spot_maniskill.run --env SpotTableBussing --scene assets/scenes/table_bussing/two_plates/len2/000.json

Creates the env (CPU simulation and rendering), resets it to a seeded default scene or a scene file,
renders the segmented point cloud, plans on it (shipped learned models by default), executes the plan
with ManiSkill's Panda motion planner — closed loop by default: re-observe after every step and replan
when the observation deviates from the prediction or a step fails — and writes to ``--out``: plan.json
(+ npz), stats.json, search_graph.png, plan_graph.png, plan_strip.png, cloud.png, execution.json,
video/episode.mp4, video/trajectory.{h5,json} (ManiSkill's trajectory format) and summary.json.

``--out`` holds one run: a folder an earlier run wrote (it has a summary.json) is cleared first, any other
non-empty folder is refused unless ``--overwrite``. summary.json is written when the run starts and
rewritten, atomically, when it ends, also on failure (with the error). Exit status: 0 success, 1 a failed
or unplanned episode, 2 bad input or configuration, 3 an internal error (traceback in OUT/error.log).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from spot_maniskill.cli import (
    EXIT_CODES,
    EXIT_FAILED,
    EXIT_OK,
    add_planner_arguments,
    add_reachability_argument,
    nonnegative_int,
    planner_from_args,
    prepare_out,
    recorded_run,
    run_cli,
    scene_for,
)
from spot_maniskill.envs import make_env
from spot_maniskill.execution.closed_loop import DEFAULT_MAX_REPLANS
from spot_maniskill.observation import require_visible
from spot_maniskill.pipeline import write_plan_outputs
from spot_maniskill.plotting import save_cloud_picture
from spot_maniskill.priors import disabled_priors
from spot_maniskill.recording import CaptionedRecordEpisode, label_trajectory, step_caption
from spot_maniskill.scene import Scene

VIDEO_SIZE = 512
VIDEO_EVERY = 3
"""Record every third control step (20 Hz control -> ~6.7 frames per simulated second, played at 10 fps)."""
PLAN_BUDGET_S = 120.0
"""Default wall-time budget of one planning call (the first plan and each replan)."""
EPISODE_BUDGET_S = 900.0
"""Default budget of an episode's execution and replanning: no replan starts after it."""


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m spot_maniskill.run", description=__doc__.splitlines()[0], epilog=EXIT_CODES
    )
    p.add_argument("--env", default="SpotBlockStacking", help="environment id or short name")
    p.add_argument(
        "--seed",
        type=nonnegative_int,
        default=0,
        help="seed of the run: the env reset (the sampled scene without --scene, the robot's start) and the "
        "planner's random choices",
    )
    p.add_argument(
        "--plan-seed",
        type=nonnegative_int,
        default=None,
        help="override the seed of the planner's own random choices (default: --seed)",
    )
    p.add_argument("--scene", type=Path, help="scene JSON file")
    add_planner_arguments(p)
    add_reachability_argument(p)
    p.add_argument("--open-loop", action="store_true", help="execute the first plan without replanning")
    p.add_argument("--max-replans", type=nonnegative_int, default=DEFAULT_MAX_REPLANS)
    p.add_argument(
        "--plan-budget",
        type=float,
        default=PLAN_BUDGET_S,
        help="seconds one planning call (plan or replan) may take; 0 = expansions only (default %(default)s)",
    )
    p.add_argument(
        "--episode-budget",
        type=float,
        default=EPISODE_BUDGET_S,
        help="seconds of execution and replanning after which no replan starts; 0 = none (default %(default)s)",
    )
    p.add_argument("--no-video", action="store_true")
    p.add_argument("--out", type=Path, default=Path("out/run"))
    p.add_argument("--overwrite", action="store_true", help="clear a non-empty --out that no run wrote")
    args = p.parse_args(argv)
    for flag in ("plan_budget", "episode_budget"):
        if getattr(args, flag) < 0:
            p.error(f"--{flag.replace('_', '-')} must be >= 0")
    return args


def _log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def run(args: argparse.Namespace) -> dict:
    """One episode; returns the summary dict (also written to ``summary.json``)."""
    env_id, scene = scene_for(args.env, args.scene)
    planner = planner_from_args(
        env_id,
        scene.goal if scene is not None else None,  # a sampled scene has the task's default goal
        args,
        max_seconds=args.plan_budget or None,
    )
    prepare_out(args.out, args.overwrite)
    summary: dict[str, Any] = {
        "env_id": env_id,
        "seed": args.seed,
        "scene": str(args.scene) if args.scene else None,
        "planner": args.planner,
        "models": args.models,
        "placement": args.placement,
        "disabled_priors": sorted(disabled_priors(args.no_prior, args.learned_only)),
        "closed_loop": not args.open_loop,
    }
    with recorded_run(args.out, summary, success=False):
        summary.update(_episode(args, env_id, scene, planner))
    return summary


def _episode(args: argparse.Namespace, env_id: str, scene: Scene | None, planner) -> dict[str, Any]:
    from spot_maniskill.execution.closed_loop import ExecutionResult, execute_plan
    from spot_maniskill.execution.observe import cheap_steps, render_cloud
    from spot_maniskill.pipeline import with_reachability

    _log(f"creating {env_id} (CPU simulation and rendering)")
    t0 = time.perf_counter()
    video = not args.no_video
    env = make_env(
        env_id,
        control_mode="pd_joint_pos",
        render_mode="rgb_array" if video else None,
        human_render_camera_configs=dict(width=VIDEO_SIZE, height=VIDEO_SIZE),
    )
    # The episode is recorded in ManiSkill's trajectory format (trajectory.h5 + .json, replayable with
    # ManiSkill's replay tool, `recording.py`) and, unless --no-video, as an mp4. Recorded observations
    # share one layout: steps return cheap state_dict observations and clouds are rendered on demand.
    env = CaptionedRecordEpisode(
        env,
        output_dir=str(args.out / "video"),
        save_trajectory=True,
        trajectory_name="trajectory",
        save_video=video,
        video_fps=10,
        save_video_trigger=(lambda n: n % VIDEO_EVERY == 0) if video else None,
    )
    times = {"make_env": time.perf_counter() - t0}
    with_reachability(planner, env, not args.no_reachability)
    cheap = cheap_steps(env)
    cheap.__enter__()
    try:
        # Replayable: RecordEpisode stores seed and options as the trajectory's reset_kwargs. Always seeded,
        # since ManiSkill seeds the episode's torch RNG (the robot's initial joint noise) only on a seeded
        # reset (an unseeded one records an episode_seed that does not reproduce it), and the scene itself
        # as JSON text rather than its path (self-contained; a dict's lists would be turned into arrays).
        env.reset(seed=args.seed, options={"scene": json.dumps(scene.to_dict())} if scene else None)
        t0 = time.perf_counter()
        cloud = render_cloud(env)
        times["observe"] = time.perf_counter() - t0
        require_visible(env, cloud)
        save_cloud_picture(cloud, args.out / "cloud.png", title=f"{env_id}: observed cloud")
        _log(f"observed {cloud.summary()}")
        rng = np.random.default_rng(args.seed if args.plan_seed is None else args.plan_seed)
        t0 = time.perf_counter()
        plan = planner.plan(cloud, rng)
        times["planning"] = time.perf_counter() - t0
        write_plan_outputs(plan, args.out)
        s = plan.stats
        _log(
            f"{'plan found' if plan.found else 'no plan'} ({s.reason}) in {times['planning']:.2f} s: "
            f"{len(plan.steps)} steps, {s.generated} generated / {s.expanded} expanded nodes"
        )
        for line in plan.describe().splitlines():
            _log(f"  {line}")

        replans = 0

        def replan(new_cloud):
            nonlocal replans
            replans += 1
            _log("replanning from the new observation")
            t1 = time.perf_counter()
            new = planner.plan(new_cloud, rng)
            what = f"{len(new.steps)} steps" if new.found else f"no plan ({new.stats.reason})"
            _log(f"  replan: {what} in {time.perf_counter() - t1:.1f} s, {new.stats.expanded} expanded nodes")
            return new

        def before_step(plan, k: int, index: int) -> None:
            env.caption = step_caption(plan, k, index, replans)

        def after_step(_env, step) -> None:
            state = "ok" if step.ok else f"FAILED ({step.reason})"
            _log(f"  executed step {step.step_index + 1} ({step.object_class}#{step.object_id}): {state}")

        if plan.found:
            _log(f"executing ({'open' if args.open_loop else 'closed'} loop)")
            result = execute_plan(
                env,
                plan,
                planner_fn=replan,
                closed_loop=not args.open_loop,
                max_replans=args.max_replans,
                cloud=cloud,
                after_step=after_step,
                before_step=before_step,
                max_seconds=args.episode_budget or None,
            )
        else:  # nothing to execute: report the search statistics, don't plan the same cloud again
            result = ExecutionResult(success=False, reason="no_plan", closed_loop=not args.open_loop)
        result.to_json(args.out / "execution.json")
        times["execution"] = result.timings.get("total", 0.0)
    finally:
        cheap.__exit__(None, None, None)
        if video:
            # RecordEpisode.close() consults the frame trigger before flushing, so it may skip the video.
            env.flush_video(name="episode")
        env.close()
        trajectory = args.out / "video" / "trajectory.json"
        if trajectory.exists():
            label_trajectory(trajectory, stored_obs_mode="state_dict")
    return {
        "plan_found": plan.found,
        "plan": plan.describe().splitlines(),
        "planning": {
            "generated": s.generated,
            "expanded": s.expanded,
            "reason": s.reason,
            "timing": s.timing,
        },
        "success": result.success,
        "execution_reason": result.reason,
        "replans": result.n_replans,
        "env_steps": result.env_steps,
        "times_s": {k: round(v, 3) for k, v in times.items()},
        "videos": sorted(str(p) for p in (args.out / "video").glob("*.mp4")) if video else [],
        "trajectory": str(args.out / "video" / "trajectory.h5"),
    }


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)

    def body() -> int:
        summary = run(args)
        t = summary["times_s"]
        print(
            f"\n{summary['env_id']}: {'SUCCESS' if summary['success'] else 'FAILED'} "
            f"({summary['execution_reason']}, {summary['replans']} replans); planning "
            f"{t.get('planning', 0):.2f} s, execution {t.get('execution', 0):.1f} s, {summary['env_steps']} env "
            f"steps; outputs in {args.out}"
        )
        return EXIT_OK if summary["success"] else EXIT_FAILED

    return run_cli(body, args.out)


if __name__ == "__main__":
    sys.exit(main())
