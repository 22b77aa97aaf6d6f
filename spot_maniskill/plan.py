"""`python -m spot_maniskill.plan`: observe a scene, plan with SPOT (or a baseline), write the plan.

    python -m spot_maniskill.plan --env SpotBlockStacking --seed 3 --out out/plan
    python -m spot_maniskill.plan --env SpotBlockStacking --scene assets/scenes/block_stacking/len4/000.json \
        --planner beam --placement oracle --out out/plan_beam

Writes plan.json (+ plan.npz with the predicted clouds), stats.json, search_graph.png / plan_graph.png
(+ .dot), plan_strip.png and the observed cloud's picture. The planner sees the segmented cloud only.
``--seed`` means what it means in `spot_maniskill.run`: it seeds the env reset (with or without ``--scene``)
and the planner; ``--plan-seed`` overrides the planner's seed alone. ``--out`` holds one plan, as in
`spot_maniskill.run`: an earlier run's folder (with its summary.json) is cleared, any other non-empty
folder refused unless ``--overwrite``. Exit status: 0 a plan was found, 1 no plan, 2 bad input or
configuration, 3 an internal error (traceback in OUT/error.log).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from spot_maniskill.cli import (
    EXIT_CODES,
    EXIT_FAILED,
    EXIT_OK,
    add_planner_arguments,
    nonnegative_int,
    planner_from_args,
    prepare_out,
    recorded_run,
    run_cli,
    scene_for,
)
from spot_maniskill.envs import make_env
from spot_maniskill.observation import observe, require_visible
from spot_maniskill.pipeline import write_plan_outputs
from spot_maniskill.plotting import save_cloud_picture


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m spot_maniskill.plan", description=__doc__.splitlines()[0], epilog=EXIT_CODES
    )
    p.add_argument("--env", required=True, help="environment id or short name")
    p.add_argument("--scene", type=Path, help="scene JSON file (default: a scene sampled from --seed)")
    p.add_argument(
        "--seed",
        type=nonnegative_int,
        default=0,
        help="seed of the run, as in `spot_maniskill.run`: the env reset (the sampled scene without --scene, "
        "the robot's start) and the planner's random choices",
    )
    add_planner_arguments(p)
    p.add_argument(
        "--plan-seed",
        type=nonnegative_int,
        default=None,
        help="override the seed of the planner's own random choices (default: --seed)",
    )
    p.add_argument("--out", type=Path, default=Path("out/plan"))
    p.add_argument("--overwrite", action="store_true", help="clear a non-empty --out that no run wrote")
    return p.parse_args(argv)


def plan_scene(args: argparse.Namespace) -> int:
    env_id, scene = scene_for(args.env, args.scene)
    planner = planner_from_args(env_id, scene.goal if scene is not None else None, args)
    prepare_out(args.out, args.overwrite)
    summary = {
        "env_id": env_id,
        "seed": args.seed,
        "scene": args.scene and str(args.scene),
        "models": args.models,
    }
    with recorded_run(args.out, summary, plan_found=False):
        env = make_env(env_id)
        try:
            obs, _ = env.reset(seed=args.seed, options={"scene": scene} if scene is not None else None)
            cloud = observe(env, obs)
            require_visible(env, cloud)
        finally:
            env.close()
        save_cloud_picture(cloud, args.out / "cloud.png", title=f"{env_id}: observed cloud")
        t0 = time.perf_counter()
        plan_seed = args.seed if args.plan_seed is None else args.plan_seed
        plan = planner.plan(cloud, np.random.default_rng(plan_seed))
        wall = time.perf_counter() - t0
        files = write_plan_outputs(plan, args.out)
        s = plan.stats
        summary.update(
            plan_found=plan.found,
            plan=plan.describe().splitlines(),
            planning={"generated": s.generated, "expanded": s.expanded, "reason": s.reason, "seconds": wall},
            files=files,
        )
    print(plan.describe())
    print(
        f"{'found' if plan.found else 'no plan'} ({s.reason}) in {wall:.2f} s: {s.generated} generated, "
        f"{s.expanded} expanded nodes; time split {', '.join(f'{k} {v:.2f}s' for k, v in s.timing.items())}"
    )
    print(f"outputs: {', '.join(files.values())}")
    return EXIT_OK if plan.found else EXIT_FAILED


def main(argv=None) -> int:
    args = parse_args(argv)
    return run_cli(lambda: plan_scene(args), args.out)


if __name__ == "__main__":
    sys.exit(main())
