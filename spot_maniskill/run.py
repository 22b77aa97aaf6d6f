"""`python -m spot_maniskill.run`: observe, plan with SPOT, execute with the Panda, record a video.

    python -m spot_maniskill.run --env SpotBlockStacking --seed 0
    python -m spot_maniskill.run --env SpotTableBussing --scene assets/scenes/table_bussing/two_plates/len2/000.json

Creates the env (CPU simulation and rendering), resets it to a seeded default scene or a scene file,
renders the segmented point cloud, plans on it (shipped learned models by default), executes the plan
with ManiSkill's Panda motion planner — closed loop by default: re-observe after every step and replan
when the observation deviates from the prediction or a step fails — and writes to ``--out``: plan.json
(+ npz), stats.json, search_graph.png, plan_graph.png, plan_strip.png, cloud.png, execution.json,
video/episode.mp4, video/trajectory.{h5,json} (ManiSkill's trajectory format) and summary.json. Exit status 0 on success, 1 on a failed or unplanned episode, 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from spot_maniskill.envs import UnknownEnvError, make_env, resolve_env_id
from spot_maniskill.execution.closed_loop import DEFAULT_MAX_REPLANS
from spot_maniskill.learning.checkpoints import CheckpointError
from spot_maniskill.pipeline import (
    DEVIATIONS,
    OBJECT_SUGGESTERS,
    PLACEMENTS,
    UnknownPlannerError,
    build_planner,
    check_choices,
    write_plan_outputs,
)
from spot_maniskill.planners.configs import CONFIGS
from spot_maniskill.plotting import save_cloud_picture
from spot_maniskill.priors import UnknownPriorError, add_prior_arguments, disabled_priors
from spot_maniskill.scene import Scene, SceneError

VIDEO_SIZE = 256
VIDEO_EVERY = 3
"""Record every third control step (20 Hz control -> ~6.7 frames per simulated second, played at 10 fps)."""


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m spot_maniskill.run", description=__doc__.splitlines()[0])
    p.add_argument("--env", default="SpotBlockStacking", help="environment id or short name")
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="reset seed: the sampled scene (without --scene) and the robot's start",
    )
    p.add_argument("--scene", type=Path, help="scene JSON file")
    p.add_argument("--planner", default="spot", help=f"one of {', '.join(sorted(CONFIGS))}")
    p.add_argument("--placement", default="learned", choices=PLACEMENTS)
    p.add_argument("--object-suggester", default="learned", choices=OBJECT_SUGGESTERS)
    p.add_argument("--deviation", default="learned", choices=DEVIATIONS)
    add_prior_arguments(p)
    p.add_argument("--open-loop", action="store_true", help="execute the first plan without replanning")
    p.add_argument("--max-replans", type=int, default=DEFAULT_MAX_REPLANS)
    p.add_argument("--no-video", action="store_true")
    p.add_argument("--out", type=Path, default=Path("out/run"))
    return p.parse_args(argv)


def _log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def run(args: argparse.Namespace) -> dict:
    """One episode; returns the summary dict (also written to ``summary.json``)."""
    from mani_skill.utils.wrappers.record import RecordEpisode

    from spot_maniskill.execution.closed_loop import ExecutionResult, execute_plan
    from spot_maniskill.execution.observe import cheap_steps, render_cloud

    env_id = resolve_env_id(args.env)
    check_choices(args.planner, args.placement, args.object_suggester, args.deviation)
    off = disabled_priors(args.no_prior, args.learned_only)
    scene = Scene.load(args.scene) if args.scene else None
    if scene is not None and scene.env_id != env_id:
        raise SceneError(f"{args.scene}: scene is for {scene.env_id!r}, not {env_id!r}")
    args.out.mkdir(parents=True, exist_ok=True)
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
    # `python -m spot_maniskill.replay`) and, unless --no-video, as an mp4. Recorded observations must
    # share one layout, so steps return cheap state_dict observations and clouds are rendered on demand.
    env = RecordEpisode(
        env,
        output_dir=str(args.out / "video"),
        save_trajectory=True,
        trajectory_name="trajectory",
        save_video=video,
        video_fps=10,
        save_video_trigger=(lambda n: n % VIDEO_EVERY == 0) if video else None,
    )
    times = {"make_env": time.perf_counter() - t0}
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
        save_cloud_picture(cloud, args.out / "cloud.png", title=f"{env_id}: observed cloud")
        _log(f"observed {cloud.summary()}")
        planner = build_planner(
            env_id,
            scene.goal if scene is not None else None,  # a sampled scene has the task's default goal
            args.planner,
            args.placement,
            args.object_suggester,
            args.deviation,
            disabled_priors=off,
        )
        rng = np.random.default_rng(args.seed)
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

        def replan(new_cloud):
            _log("replanning from the new observation")
            return planner.plan(new_cloud, rng)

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
    videos = sorted(str(p) for p in (args.out / "video").glob("*.mp4")) if video else []
    summary = {
        "env_id": env_id,
        "seed": args.seed,
        "scene": str(args.scene) if args.scene else None,
        "planner": args.planner,
        "placement": args.placement,
        "disabled_priors": sorted(off),
        "closed_loop": not args.open_loop,
        "plan_found": plan.found,
        "plan": plan.describe().splitlines(),
        "planning": {"generated": s.generated, "expanded": s.expanded, "timing": s.timing},
        "success": result.success,
        "execution_reason": result.reason,
        "replans": result.n_replans,
        "env_steps": result.env_steps,
        "times_s": {k: round(v, 3) for k, v in times.items()},
        "videos": videos,
        "trajectory": str(args.out / "video" / "trajectory.h5"),
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        summary = run(args)
    except (UnknownEnvError, UnknownPlannerError, UnknownPriorError, SceneError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    t = summary["times_s"]
    print(
        f"\n{summary['env_id']}: {'SUCCESS' if summary['success'] else 'FAILED'} "
        f"({summary['execution_reason']}, {summary['replans']} replans); planning {t.get('planning', 0):.2f} s, "
        f"execution {t.get('execution', 0):.1f} s, {summary['env_steps']} env steps; outputs in {args.out}"
    )
    return 0 if summary["success"] else 1


if __name__ == "__main__":
    sys.exit(main())
