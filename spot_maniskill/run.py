"""`python -m spot_maniskill.run`: the main job on a default scene.

For each requested environment: create it, reset to a seeded default scene, render one segmented point
cloud, save a picture of it (plus the cloud and the scene file) under ``--out``, and print a summary
with timings.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from spot_maniskill.envs import ENV_IDS, UnknownEnvError, make_env, resolve_env_id
from spot_maniskill.observation import observe, time_observation
from spot_maniskill.plotting import save_cloud_picture


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m spot_maniskill.run", description=__doc__.splitlines()[0])
    p.add_argument("--env", action="append", help="environment id or short name (repeatable; default: all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scene", type=Path, help="scene JSON file to reset to (one --env only)")
    p.add_argument("--out", type=Path, default=Path("out/run"))
    return p.parse_args(argv)


def run_env(env_id: str, seed: int, scene: Path | None, out: Path) -> dict:
    t0 = time.perf_counter()
    env = make_env(env_id)
    t_make = time.perf_counter() - t0
    try:
        t0 = time.perf_counter()
        options = {"scene": scene} if scene is not None else None
        obs, _ = env.reset(seed=seed, options=options)
        t_reset = time.perf_counter() - t0
        cloud = observe(env, obs)
        t_obs = time_observation(env, repeats=3)
        info = env.unwrapped.evaluate()
        folder = out / env_id
        folder.mkdir(parents=True, exist_ok=True)
        picture = save_cloud_picture(cloud, folder / "cloud.png", title=f"{env_id} seed {seed}")
        cloud.to_npz(folder / "cloud.npz")
        env.unwrapped.episode_scene().save(folder / "scene.json")
        missing = cloud.missing_objects()
        return {
            "env_id": env_id,
            "seed": seed,
            "make_s": round(t_make, 3),
            "reset_s": round(t_reset, 3),
            "observe_s": round(t_obs, 3),
            "cloud": cloud.summary(),
            "missing_objects": missing,
            "success": bool(info["success"][0]),
            "picture": str(picture),
        }
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        env_ids = [resolve_env_id(e) for e in args.env] if args.env else list(ENV_IDS)
    except UnknownEnvError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.scene is not None and len(env_ids) != 1:
        print("error: --scene needs exactly one --env", file=sys.stderr)
        return 2
    results = []
    for env_id in env_ids:
        print(f"[{env_id}] creating, resetting (seed {args.seed}) and observing ...", flush=True)
        r = run_env(env_id, args.seed, args.scene, args.out)
        results.append(r)
        print(
            f"[{env_id}] make {r['make_s']:.1f} s, reset {r['reset_s']:.2f} s, observe {r['observe_s']:.3f} s; "
            f"{r['cloud']}; success={r['success']}; picture {r['picture']}"
        )
        if r["missing_objects"]:
            print(f"[{env_id}] warning: no points for {r['missing_objects']} (occluded)")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps(results, indent=1))
    print(f"summary written to {args.out / 'summary.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
