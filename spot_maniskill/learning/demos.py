"""Task-agnostic demonstrations from the simulator: random feasible single-object moves.

Each episode resets the env to a sampled scene and chains ``moves`` transitions: the env proposes a
feasible move (`sample_demo_move`: a free object onto the table, onto/into another object, onto the
shelf), the object is placed there, physics settles with the arm held still, and the rendered
segmented clouds before and after are recorded with the applied world-frame transform (from the
simulator poses: labels only). Not goal-directed. Output: one npz per episode (`data.py` schema).
Episodes run on ``--workers`` processes (``--backend ray``: on a Ray cluster); each episode starts from a
freshly built simulator scene, so the files are the same for any worker count.

    python -m spot_maniskill.learning.demos --env SpotBlockStacking --episodes 100 --moves 4 \
        --seed 0 --workers 2 --out data/demos/SpotBlockStacking-v1

``--kwarg KEY=VALUE`` sets an env kwarg of every episode; ``--mix num_blocks=3,4,5`` varies one over the
episodes in turn (mixed object counts in one dataset).
"""

from __future__ import annotations

import argparse
import json
from functools import partial
from pathlib import Path

import numpy as np
import torch
from mani_skill.utils.structs.pose import Pose

from spot_maniskill import se3
from spot_maniskill.envs import resolve_env_id, worker_env
from spot_maniskill.learning.data import Transition, episode_path, write_episode
from spot_maniskill.observation import observe
from spot_maniskill.parallel import (
    GenerationError,
    ParallelConfig,
    add_parallel_arguments,
    config_from_args,
    run_episodes,
)
from spot_maniskill.suites import parse_kwarg

GENERATOR = "spot-maniskill teleport-and-settle v3 (free-object labels, packed shelf moves)"


def settle(env, max_sim_steps: int = 300, tol: float = 2e-3, check_every: int = 10) -> int:
    """Step the physics (arm held by its joint drives, no observation rendered) until every object is
    slower than ``tol`` m/s; returns the number of simulation steps taken."""
    base = env.unwrapped
    for step in range(1, max_sim_steps + 1):
        base.scene.step()
        if step % check_every == 0:
            v = torch.stack([a.linear_velocity[0] for a in base.objects])
            if float(v.norm(dim=1).max()) < tol:
                return step
    return max_sim_steps


def teleport(env, object_id: int, pose7: np.ndarray) -> None:
    actor = env.unwrapped.objects[object_id]
    pose = torch.tensor(pose7, dtype=torch.float32)[None]
    actor.set_pose(Pose.create_from_pq(p=pose[:, :3], q=pose[:, 3:]))
    actor.set_linear_velocity(torch.zeros((1, 3)))
    actor.set_angular_velocity(torch.zeros((1, 3)))


def generate_episode(env, seed: int, moves: int, rng: np.random.Generator) -> list[Transition]:
    env.reset(seed=seed, options={"reconfigure": True})  # a fresh simulator scene: no history
    base = env.unwrapped
    env_id = base.spec.id
    before = observe(env)
    out = []
    for t in range(moves):
        free = tuple(base.free_object_ids())
        oid, target = base.sample_demo_move(rng)
        pose0 = se3.pose_to_matrix(base.object_poses()[0, oid].cpu().numpy())
        teleport(env, oid, target)
        settle(env)
        pose1 = se3.pose_to_matrix(base.object_poses()[0, oid].cpu().numpy())
        after = observe(env)
        out.append(
            Transition(before, after, oid, pose1 @ se3.invert(pose0), env_id, seed, index=t, free_ids=free)
        )
        before = after
    return out


def episode_seed(seed: int, e: int) -> int:
    """The env and rng seed of a run's ``e``-th episode: the runs of different base seeds never overlap."""
    return seed * 100_000 + e


def episode_kwargs(env_kwargs: dict, mix: dict[str, list] | None, e: int) -> dict:
    """The env kwargs of a run's ``e``-th episode: ``env_kwargs`` with each key of ``mix`` taking its
    values in turn (episode ``e`` the ``e mod k``-th of k), so a run of ``k * n`` episodes holds ``n`` of
    each (``{"num_blocks": [3, 4, 5]}``: mixed object counts)."""
    return {**env_kwargs, **{key: values[e % len(values)] for key, values in (mix or {}).items()}}


def parse_mix(text: str) -> tuple[str, list]:
    """``KEY=V1,V2,...`` (JSON values) -> ``(KEY, [V1, V2, ...])``; raises ValueError on a malformed one."""
    key, sep, values = text.partition("=")
    items = [v.strip() for v in values.split(",")] if sep else []
    if not key or not items or "" in items:
        raise ValueError(f"--mix {text!r}: expected KEY=V1,V2,... (e.g. num_blocks=3,4,5)")
    return key, [parse_kwarg(f"{key}={v}")[1] for v in items]


def add_env_arguments(parser: argparse.ArgumentParser) -> None:
    """``--kwarg`` (an env kwarg of every episode) and ``--mix`` (one that varies over episodes)."""
    parser.add_argument("--kwarg", action="append", default=[], help="env kwarg KEY=VALUE (JSON value)")
    parser.add_argument(
        "--mix", action="append", default=[], metavar="KEY=V1,V2,...",
        help="env kwarg that varies over episodes: episode e takes the (e mod k)-th of the k values "
             "(e.g. num_blocks=3,4,5 for mixed object counts); repeatable",
    )  # fmt: skip


def env_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> tuple[dict, dict]:
    """The ``(env_kwargs, mix)`` of `add_env_arguments`'s flags; a malformed ``--mix`` exits 2."""
    try:
        mix = dict(map(parse_mix, args.mix))
    except ValueError as e:
        parser.error(str(e))
    return dict(map(parse_kwarg, args.kwarg)), mix


def _write_one(
    env_id: str, env_kwargs: dict, mix: dict | None, out: Path, moves: int, seed: int, e: int
) -> Path:
    kwargs = episode_kwargs(env_kwargs, mix, e)
    env = worker_env(env_id, **kwargs)
    ep_seed = episode_seed(seed, e)
    transitions = generate_episode(env, ep_seed, moves, np.random.default_rng(ep_seed))
    meta = {"generator": GENERATOR, "moves": moves, "base_seed": seed, "env_kwargs": kwargs}
    return write_episode(episode_path(out, env_id, ep_seed), transitions, meta)


def generate(
    env_name: str,
    out: Path,
    episodes: int,
    moves: int,
    seed: int,
    progress: bool = True,
    parallel: ParallelConfig | None = None,
    mix: dict[str, list] | None = None,
    **env_kwargs,
) -> list[Path]:
    """Write ``episodes`` episode files of ``moves`` transitions each, on ``parallel``'s workers; the files
    depend on ``seed`` only (not on the worker count or backend). ``mix`` varies env kwargs over the
    episodes (`episode_kwargs`). Raises `GenerationError` naming the episodes that failed, after the others
    are written."""
    env_id = resolve_env_id(env_name)
    fn = partial(_write_one, env_id, env_kwargs, mix, Path(out).resolve(), moves, seed)
    return run_episodes(fn, episodes, parallel or ParallelConfig(workers=1), f"demos {env_id}", progress)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(
        prog="python -m spot_maniskill.learning.demos", description=__doc__.splitlines()[0]
    )
    p.add_argument("--env", required=True)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--moves", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    add_env_arguments(p)
    add_parallel_arguments(p, workers=1)
    args = p.parse_args(argv)
    env_kwargs, mix = env_arguments(p, args)
    parallel = config_from_args(p, args)
    try:
        paths = generate(
            args.env, args.out, args.episodes, args.moves, args.seed, parallel=parallel, mix=mix, **env_kwargs
        )
    except GenerationError as e:
        raise SystemExit(f"{p.prog}: {e}") from None
    n = args.episodes * args.moves
    print(json.dumps({"episodes": len(paths), "transitions": n, "out": str(args.out)}))


if __name__ == "__main__":
    main()
