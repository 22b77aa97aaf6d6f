"""`python -m spot_maniskill.plan`: observe a scene, plan with SPOT (or a baseline), write the plan.

    python -m spot_maniskill.plan --env SpotBlockStacking --seed 3 --out out/plan
    python -m spot_maniskill.plan --env SpotBlockStacking --scene assets/scenes/block_stacking/len4/000.json \
        --planner beam --placement oracle --out out/plan_beam

Writes plan.json (+ plan.npz with the predicted clouds), stats.json, search_graph.png / plan_graph.png
(+ .dot), plan_strip.png and the observed cloud's picture. The planner sees the segmented cloud only.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from spot_maniskill.envs import UnknownEnvError, make_env, resolve_env_id
from spot_maniskill.observation import observe
from spot_maniskill.pipeline import (
    DEVIATIONS,
    OBJECT_SUGGESTERS,
    PLACEMENTS,
    UnknownPlannerError,
    build_planner,
    write_plan_outputs,
)
from spot_maniskill.planners.configs import CONFIGS
from spot_maniskill.planners.factories import MissingCheckpointError
from spot_maniskill.plotting import save_cloud_picture
from spot_maniskill.scene import SceneError


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m spot_maniskill.plan", description=__doc__.splitlines()[0])
    p.add_argument("--env", required=True, help="environment id or short name")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--scene", type=Path, help="scene JSON file")
    src.add_argument("--seed", type=int, default=0, help="reset seed when no scene is given")
    p.add_argument("--planner", default="spot", help=f"one of {', '.join(sorted(CONFIGS))}")
    p.add_argument("--placement", default="learned", choices=PLACEMENTS)
    p.add_argument("--object-suggester", default="learned", choices=OBJECT_SUGGESTERS)
    p.add_argument("--deviation", default="learned", choices=DEVIATIONS)
    p.add_argument("--plan-seed", type=int, default=0, help="seed of the planner's own random choices")
    p.add_argument("--out", type=Path, default=Path("out/plan"))
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        env_id = resolve_env_id(args.env)
        env = make_env(env_id)
        try:
            options = {"scene": args.scene} if args.scene else None
            obs, _ = env.reset(seed=None if args.scene else args.seed, options=options)
            scene = env.unwrapped.episode_scene()
            cloud = observe(env, obs)
        finally:
            env.close()
        planner = build_planner(scene, args.planner, args.placement, args.object_suggester, args.deviation)
    except (UnknownEnvError, UnknownPlannerError, SceneError, MissingCheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    save_cloud_picture(cloud, args.out / "cloud.png", title=f"{env_id}: observed cloud")
    t0 = time.perf_counter()
    plan = planner.plan(cloud, np.random.default_rng(args.plan_seed))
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
