"""`python -m spot_maniskill.plan`: observe a scene, plan with SPOT (or a baseline), write the plan.

    python -m spot_maniskill.plan --env SpotBlockStacking --seed 3 --out out/plan
    python -m spot_maniskill.plan --env SpotBlockStacking --scene assets/scenes/block_stacking/len4/000.json \
        --planner beam --placement oracle --out out/plan_beam

Writes plan.json (+ plan.npz with the predicted clouds), stats.json, search_graph.png / plan_graph.png
(+ .dot), plan_strip.png and the observed cloud's picture. The planner sees the segmented cloud only.
``--seed`` means what it means in `spot_maniskill.run`: it seeds the env reset (with or without ``--scene``)
and the planner; ``--plan-seed`` overrides the planner's seed alone.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from spot_maniskill.envs import UnknownEnvError, make_env, resolve_env_id
from spot_maniskill.learning.checkpoints import CheckpointError
from spot_maniskill.observation import observe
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


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m spot_maniskill.plan", description=__doc__.splitlines()[0])
    p.add_argument("--env", required=True, help="environment id or short name")
    p.add_argument("--scene", type=Path, help="scene JSON file (default: a scene sampled from --seed)")
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the run, as in `spot_maniskill.run`: the env reset (the sampled scene without --scene, "
        "the robot's start) and the planner's random choices",
    )
    p.add_argument("--planner", default="spot", help=f"one of {', '.join(sorted(CONFIGS))}")
    p.add_argument("--placement", default="learned", choices=PLACEMENTS)
    p.add_argument("--object-suggester", default="learned", choices=OBJECT_SUGGESTERS)
    p.add_argument("--deviation", default="learned", choices=DEVIATIONS)
    add_prior_arguments(p)
    p.add_argument(
        "--plan-seed",
        type=int,
        default=None,
        help="override the seed of the planner's own random choices (default: --seed)",
    )
    p.add_argument("--out", type=Path, default=Path("out/plan"))
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        env_id = resolve_env_id(args.env)
        check_choices(args.planner, args.placement, args.object_suggester, args.deviation)
        off = disabled_priors(args.no_prior, args.learned_only)
        scene = Scene.load(args.scene) if args.scene else None
        if scene is not None and scene.env_id != env_id:
            raise SceneError(f"{args.scene}: scene is for {scene.env_id!r}, not {env_id!r}")
        planner = build_planner(
            env_id,
            scene.goal if scene is not None else None,  # a sampled scene has the task's default goal
            args.planner,
            args.placement,
            args.object_suggester,
            args.deviation,
            disabled_priors=off,
        )
        env = make_env(env_id)
        try:
            options = {"scene": scene} if scene is not None else None
            obs, _ = env.reset(seed=args.seed, options=options)
            cloud = observe(env, obs)
        finally:
            env.close()
    except (UnknownEnvError, UnknownPlannerError, UnknownPriorError, SceneError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    save_cloud_picture(cloud, args.out / "cloud.png", title=f"{env_id}: observed cloud")
    t0 = time.perf_counter()
    plan_seed = args.seed if args.plan_seed is None else args.plan_seed
    plan = planner.plan(cloud, np.random.default_rng(plan_seed))
    wall = time.perf_counter() - t0
    files = write_plan_outputs(plan, args.out)
    s = plan.stats
    print(plan.describe())
    print(
        f"{'found' if plan.found else 'no plan'} ({s.reason}) in {wall:.2f} s: {s.generated} generated, "
        f"{s.expanded} expanded nodes; time split {', '.join(f'{k} {v:.2f}s' for k, v in s.timing.items())}"
    )
    print(f"outputs: {', '.join(files.values())}")
    return 0 if plan.found else 1


if __name__ == "__main__":
    sys.exit(main())
