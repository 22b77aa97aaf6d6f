"""Model-deviation samples from the simulator (the MDE's training data, `spot-maniskill-mde/1`).

For each episode (env seed) and each of ``actions`` actions: reset to the seed's scene, observe the
start cloud, draw a feasible single-object move (`sample_demo_move`) and, with probability
``p_perturb``, shift its target horizontally by up to ``max_offset`` (so that some placements overhang
and fall: the deviations the MDE must learn); with probability ``p_any`` the moved object may be one that
carries others (``p_loaded``: must, when one does). The *predicted* next cloud is the start cloud with
the intended transform applied to the object; the *executed* next cloud is observed after teleporting the
object there and letting physics settle (`demos.teleport` / `demos.settle`). With ``--carry-load`` what
rests on the moved object is teleported along with it (a rim grasp carries the cup on a plate; left
behind, the cup only drops by the plate's thickness, a deviation that table bussing's eps of 0.01 m²
hides). The raw label is
`mde.deviation_label(predicted, executed, start, eps)` with the task's ε (`TaskDefinition.mde_labels`).

    python -m spot_maniskill.learning.mde_demos --env SpotBlockStacking --episodes 100 --actions 5 \
        --seed 0 --workers 2 --out data/mde/SpotBlockStacking-v1

Episodes run on ``--workers`` processes (``--backend ray``: on a Ray cluster); each starts from a freshly
built simulator scene, so the files are the same for any worker count.

With ``--proposals learned`` the actions are instead the trained placement suggester's own proposals
(SPOT's labelling): per episode, for every visible object, the k (default 5) transforms the shipped
placement checkpoint suggests on the start cloud, each executed from a fresh reset (one-step rollouts).

Teleport-and-settle measures the physics of the placement only; deviations of the motion-planned
executor (grasp slip, collisions on the way) need the executor in the loop (SPOT's ``use_teleport
False``), which this generator does not do yet.
"""

from __future__ import annotations

import argparse
import json
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from spot_maniskill import se3
from spot_maniskill.learning.data import DeviationSample, episode_path, write_mde_episode
from spot_maniskill.learning.demos import add_env_arguments, env_arguments, episode_kwargs, episode_seed
from spot_maniskill.learning.mde import labelled_sample, mde_labels_for
from spot_maniskill.parallel import (
    GenerationError,
    ParallelConfig,
    add_parallel_arguments,
    config_from_args,
    run_episodes,
)

GENERATOR = "spot-maniskill mde teleport-and-settle v1"


def generate_episode(
    env,
    seed: int,
    actions: int,
    rng,
    p_perturb: float,
    max_offset: float,
    eps: float,
    p_any: float = 0.3,
    carry: bool = False,
    p_loaded: float = 0.0,
):
    from spot_maniskill.observation import observe

    base = env.unwrapped
    out = []
    for a in range(actions):
        env.reset(seed=seed, options={"reconfigure": a == 0})  # the episode starts from a fresh scene
        start = observe(env)
        # with probability p_any the moved object may carry others (a plate with a cup on it); the
        # prediction moves the plate only, so a load that rides along (carry) deviates by the whole move
        oid, target = base.sample_demo_move(rng, any_object=bool(rng.random() < p_any))
        loaded = [i for i in range(len(base.objects)) if base.load_on(i)] if p_loaded > 0 else []
        if loaded and rng.random() < p_loaded:  # a loaded object's move, by rejection (no physics run)
            for _ in range(50):
                if oid in loaded:
                    break
                oid, target = base.sample_demo_move(rng, any_object=True)
        target = np.array(target, dtype=np.float64)
        if rng.random() < p_perturb:
            a = rng.uniform(-np.pi, np.pi)
            target[:2] += rng.uniform(0, max_offset) * np.array([np.cos(a), np.sin(a)])
        pose0 = se3.pose_to_matrix(base.object_poses()[0, oid].cpu().numpy())
        T = se3.pose_to_matrix(target) @ se3.invert(pose0)
        out.append(_execute_and_label(env, start, int(oid), T, target, eps, seed, carry))
    return out


def _execute_and_label(
    env, start, oid: int, T: np.ndarray, target7: np.ndarray, eps: float, seed: int, carry: bool = False
):
    """Teleport ``oid`` to ``target7`` (with ``carry``, its load too, by the same world motion, as it
    rides along in a rim grasp), let physics settle, observe, and label against the prediction (``start``
    with ``T`` applied to the object only)."""
    from spot_maniskill.learning.demos import settle, teleport
    from spot_maniskill.observation import observe

    base = env.unwrapped
    if carry:
        poses = base.object_poses()[0].cpu().numpy().astype(np.float64)
        motion = se3.pose_to_matrix(target7) @ se3.invert(se3.pose_to_matrix(poses[oid]))
        for j in base.load_on(oid):
            teleport(env, j, se3.matrix_to_pose(motion @ se3.pose_to_matrix(poses[j])))
    teleport(env, oid, target7)
    settle(env)
    executed = observe(env)
    return labelled_sample(start, executed, oid, T, eps, env.unwrapped.spec.id, seed)


PROPOSAL_LIFT = 0.003
"""Proposals are executed this far above the suggested pose (as the demos drop from 3 mm), so a
suggestion resting exactly on its support does not start in penetration."""


def generate_proposal_episode(
    env, seed: int, k: int, rng, proposer, eps: float, carry: bool = False
) -> list[DeviationSample]:
    """One-step rollouts of the placement suggester's k proposals for every visible object."""
    from spot_maniskill.observation import observe

    base = env.unwrapped
    env.reset(seed=seed, options={"reconfigure": True})  # the episode starts from a fresh scene
    start = observe(env)
    out = []
    for oid in start.movable_ids:
        Ts, _ = proposer.suggest(start, [oid], k, rng)[0]
        for T in Ts:
            env.reset(seed=seed)
            pose0 = se3.pose_to_matrix(base.object_poses()[0, oid].cpu().numpy())
            target = np.asarray(T, dtype=np.float64) @ pose0
            target[2, 3] += PROPOSAL_LIFT
            out.append(
                _execute_and_label(env, start, int(oid), T, se3.matrix_to_pose(target), eps, seed, carry)
            )
    return out


_PROPOSERS: dict[str, Any] = {}


def _proposer(env_id: str):
    """The shipped placement suggester, loaded once per worker process."""
    if env_id not in _PROPOSERS:
        from spot_maniskill.pipeline import placement_suggester

        _PROPOSERS[env_id] = placement_suggester(env_id)
    return _PROPOSERS[env_id]


def _write_one(env_id: str, out: Path, settings: dict, seed: int, e: int) -> Path:
    from spot_maniskill.envs import worker_env

    s = settings
    kwargs = episode_kwargs(s["env_kwargs"], s["mix"], e)
    env = worker_env(env_id, **kwargs)
    eps = mde_labels_for(env_id).eps
    ep_seed = episode_seed(seed, e)
    rng = np.random.default_rng(ep_seed)
    if s["proposals"] == "random":
        samples = generate_episode(
            env, ep_seed, s["actions"], rng, s["p_perturb"], s["max_offset"], eps, s["p_any"], s["carry"],
            s["p_loaded"],
        )  # fmt: skip
    else:
        samples = generate_proposal_episode(env, ep_seed, s["k"], rng, _proposer(env_id), eps, s["carry"])
    random_moves = s["proposals"] == "random"
    meta = {
        "generator": GENERATOR,
        "proposals": s["proposals"],
        "actions": s["actions"] if random_moves else None,
        "k": None if random_moves else s["k"],
        "p_perturb": s["p_perturb"],
        "max_offset": s["max_offset"],
        "p_any": s["p_any"] if random_moves else None,
        "p_loaded": s["p_loaded"] if random_moves else None,
        "carry": s["carry"],
        "env_kwargs": kwargs,
    }
    return write_mde_episode(episode_path(out, env_id, ep_seed, "mde"), samples, meta)


def generate(env_name: str, out: Path, episodes: int, actions: int, seed: int, p_perturb: float = 0.5,
             max_offset: float = 0.04, progress: bool = True, proposals: str = "random",
             k: int = 5, p_any: float = 0.3, carry: bool = False,
             p_loaded: float = 0.0, parallel: ParallelConfig | None = None,
             env_kwargs: dict | None = None, mix: dict[str, list] | None = None) -> list[Path]:  # fmt: skip
    """Write ``episodes`` sample files on ``parallel``'s workers (default: this process); the files depend
    on the arguments only, not on the worker count or backend. ``env_kwargs`` go to every episode's env,
    ``mix`` varies env kwargs over the episodes (`demos.episode_kwargs`)."""
    from spot_maniskill.envs import resolve_env_id

    env_id = resolve_env_id(env_name)
    if proposals not in ("random", "learned"):
        raise ValueError(f"proposals must be 'random' or 'learned', got {proposals!r}")
    settings = dict(
        proposals=proposals, actions=actions, k=k, p_perturb=p_perturb, max_offset=max_offset, p_any=p_any,
        carry=carry, p_loaded=p_loaded, env_kwargs=env_kwargs or {}, mix=mix or {},
    )  # fmt: skip
    fn = partial(_write_one, env_id, Path(out).resolve(), settings, seed)
    config = parallel or ParallelConfig(workers=1)
    return run_episodes(fn, episodes, config, f"mde samples {env_id}", progress)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(
        prog="python -m spot_maniskill.learning.mde_demos", description=__doc__.splitlines()[0]
    )
    p.add_argument("--env", required=True)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--actions", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--p-perturb", type=float, default=0.5)
    p.add_argument("--max-offset", type=float, default=0.04)
    p.add_argument("--proposals", choices=["random", "learned"], default="random",
                   help="random feasible moves, or the shipped placement suggester's k proposals")  # fmt: skip
    p.add_argument("--k", type=int, default=5, help="proposals per object with --proposals learned")
    p.add_argument("--p-any", type=float, default=0.3,
                   help="random moves: probability that the moved object may be one carrying others")  # fmt: skip
    p.add_argument("--carry-load", action="store_true",
                   help="teleport what rests on the moved object along with it (a rim grasp carries a cup "
                        "on a plate), instead of leaving it to drop")  # fmt: skip
    p.add_argument("--p-loaded", type=float, default=0.0,
                   help="random moves: probability of moving an object that carries others, when there is one")  # fmt: skip
    p.add_argument("--out", type=Path, required=True)
    add_env_arguments(p)
    add_parallel_arguments(p, workers=1)
    a = p.parse_args(argv)
    env_kwargs, mix = env_arguments(p, a)
    parallel = config_from_args(p, a)
    try:
        paths = generate(a.env, a.out, a.episodes, a.actions, a.seed, a.p_perturb, a.max_offset,
                         proposals=a.proposals, k=a.k, p_any=a.p_any, carry=a.carry_load,
                         p_loaded=a.p_loaded, parallel=parallel, env_kwargs=env_kwargs, mix=mix)  # fmt: skip
    except GenerationError as e:
        raise SystemExit(f"{p.prog}: {e}") from None
    print(json.dumps({"episodes": len(paths), "out": str(a.out)}))


if __name__ == "__main__":
    main()
