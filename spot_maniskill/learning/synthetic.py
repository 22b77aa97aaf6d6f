"""Synthetic demonstrations for tests and toy training (no simulator): clouds of boxes and discs.

The simulator's env ids (``SpotBlockStacking-v1``, ``SpotTableBussing-v1``) are accepted as aliases of
the matching generator, so a model for a task can be trained and tested end to end without rendering.

``stacking`` (env id ``SynthStacking``):
three 5 cm cubes (open bottom, surface points) on a table patch. With probability 1/2 all three stand
free and the demo puts a random cube on one of the two others (two goal modes); otherwise two cubes
form a stack and the demo puts the lone cube on top of it (one mode, and the object suggester can
learn "move the lone cube"). The goal yaw equals the support's yaw modulo 90 deg (plus noise).

``bussing`` (``SynthBussing``): two plates (flat discs) and one bowl (disc + wall); the demo puts the
bowl on one of the plates (two modes, yaw irrelevant).

Everything is seeded by a ``numpy.random.Generator``; `write_synthetic_demos` writes the
``spot-maniskill-demos/1`` format of `data.py`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from spot_maniskill import se3
from spot_maniskill.cloud import TABLE_ID, SegmentedCloud
from spot_maniskill.learning.data import (
    DeviationSample,
    Transition,
    episode_path,
    write_episode,
    write_mde_episode,
)

CUBE = 0.05
BLOCK_CLASSES = {0: "red_block", 1: "green_block", 2: "blue_block"}
ENV_ALIASES = {"SpotBlockStacking-v1": "stacking", "SynthStacking": "stacking", "stacking": "stacking"}
ENV_ALIASES.update({"SpotTableBussing-v1": "bussing", "SynthBussing": "bussing", "bussing": "bussing"})


def cube_points(n: int, rng: np.random.Generator, size: float = CUBE) -> np.ndarray:
    """Points on the top and four side faces of a cube centred at the origin (object frame)."""
    h = size / 2
    face = rng.integers(0, 5, n)
    u, v = rng.uniform(-h, h, (2, n))
    p = np.zeros((n, 3))
    p[face == 0] = np.stack([u, v, np.full(n, h)], -1)[face == 0]
    p[face == 1] = np.stack([np.full(n, h), u, v], -1)[face == 1]
    p[face == 2] = np.stack([np.full(n, -h), u, v], -1)[face == 2]
    p[face == 3] = np.stack([u, np.full(n, h), v], -1)[face == 3]
    p[face == 4] = np.stack([u, np.full(n, -h), v], -1)[face == 4]
    return p


def disc_points(n: int, rng: np.random.Generator, radius: float, height: float, wall: bool) -> np.ndarray:
    """A plate (top disc) or a bowl (bottom disc + wall), centred at the origin."""
    r = radius * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(0, 2 * np.pi, n)
    p = np.stack([r * np.cos(a), r * np.sin(a), np.full(n, height / 2)], -1)
    if wall:
        on_wall = rng.uniform(size=n) < 0.6
        p[:, 2] = -height / 2
        p[on_wall, 0] = radius * np.cos(a[on_wall])
        p[on_wall, 1] = radius * np.sin(a[on_wall])
        p[on_wall, 2] = rng.uniform(-height / 2, height / 2, on_wall.sum())
    return p


def table_points(n: int, rng: np.random.Generator, centre: np.ndarray, half: float = 0.25) -> np.ndarray:
    xy = rng.uniform(-half, half, (n, 2)) + centre[:2]
    return np.concatenate([xy, np.zeros((n, 1))], -1)


def _pose(xyz, yaw) -> np.ndarray:
    return se3.make_transform(se3.rot_z(yaw), np.asarray(xyz, dtype=np.float64))


def _free_positions(rng, centre, n, min_sep, half=0.17):
    for _ in range(1000):
        xy = rng.uniform(-half, half, (n, 2)) + centre[:2]
        d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(n) * 9
        if d.min() >= min_sep:
            return xy
    raise RuntimeError("could not place objects")


def _cloud(objects: dict[int, tuple[np.ndarray, np.ndarray]], table: np.ndarray, classes, rng, noise):
    pts, ids = [table], [np.full(len(table), TABLE_ID)]
    for oid, (local, pose) in objects.items():
        pts.append(se3.apply(pose, local))
        ids.append(np.full(len(local), oid))
    p = np.concatenate(pts)
    p = p + rng.normal(0, noise, p.shape)
    return SegmentedCloud(p.astype(np.float32), np.concatenate(ids), classes)


def stacking_scene(rng: np.random.Generator, n_cube: int = 128, n_table: int = 192):
    """Returns (poses {id: 4x4}, local point sets {id: (n,3)}, table points, moved id, goal pose,
    goal candidates (G,3), kind)."""
    centre = np.array([*rng.uniform(-0.3, 0.3, 2), 0.0])
    yaws = rng.uniform(-np.pi, np.pi, 3)
    ids = [0, 1, 2]
    local = {i: cube_points(n_cube, rng) for i in ids}
    kind = "free" if rng.uniform() < 0.5 else "stack"
    if kind == "free":
        xy = _free_positions(rng, centre, 3, 0.1)
        poses = {i: _pose([*xy[i], CUBE / 2], yaws[i]) for i in ids}
        moved = int(rng.integers(3))
        others = [i for i in ids if i != moved]
        support = others[int(rng.integers(2))]
        candidates = [poses[o][:3, 3] + [0, 0, CUBE] for o in others]
    else:
        xy = _free_positions(rng, centre, 2, 0.1)
        bottom, top, moved = rng.permutation(3).tolist()
        poses = {
            bottom: _pose([*xy[0], CUBE / 2], yaws[bottom]),
            top: _pose([*xy[0] + rng.normal(0, 0.003, 2), 1.5 * CUBE], yaws[bottom] + rng.normal(0, 0.05)),
            moved: _pose([*xy[1], CUBE / 2], yaws[moved]),
        }
        support = top
        candidates = [poses[top][:3, 3] + [0, 0, CUBE]]
    sup = poses[support]
    k90 = rng.integers(4) * np.pi / 2
    goal = _pose(sup[:3, 3] + [*rng.normal(0, 0.002, 2), CUBE], se3.yaw_of(sup) + k90 + rng.normal(0, 0.03))
    table = table_points(n_table, rng, centre)
    return poses, local, table, moved, goal, np.array(candidates), kind


def bussing_scene(rng: np.random.Generator, n_obj: int = 128, n_table: int = 192):
    centre = np.array([*rng.uniform(-0.3, 0.3, 2), 0.0])
    xy = _free_positions(rng, centre, 3, 0.22, half=0.15)
    local = {0: disc_points(n_obj, rng, 0.09, 0.02, False), 1: disc_points(n_obj, rng, 0.09, 0.02, False)}
    local[2] = disc_points(n_obj, rng, 0.06, 0.05, True)
    yaws = rng.uniform(-np.pi, np.pi, 3)
    poses = {
        0: _pose([*xy[0], 0.01], yaws[0]),
        1: _pose([*xy[1], 0.01], yaws[1]),
        2: _pose([*xy[2], 0.025], yaws[2]),
    }
    support = int(rng.integers(2))
    cands = np.array([poses[s][:3, 3] + [0, 0, 0.035] for s in (0, 1)])
    goal = _pose(cands[support] + [*rng.normal(0, 0.003, 2), 0], rng.uniform(-np.pi, np.pi))
    return poses, local, table_points(n_table, rng, centre), 2, goal, cands, "bussing"


BUSSING_CLASSES = {0: "plate", 1: "plate", 2: "bowl"}


def make_transition(env: str, seed: int, noise: float = 0.001) -> Transition:
    """One synthetic demo transition, fully determined by (env, seed)."""
    kind = ENV_ALIASES[env]
    rng = np.random.default_rng(seed)
    if kind == "stacking":
        poses, local, table, moved, goal, cands, _ = stacking_scene(rng)
        classes = BLOCK_CLASSES
    else:
        poses, local, table, moved, goal, cands, _ = bussing_scene(rng)
        classes = BUSSING_CLASSES
    objects = {i: (local[i], poses[i]) for i in poses}
    before = _cloud(objects, table, classes, rng, noise)
    T = goal @ se3.invert(poses[moved])
    after_objects = dict(objects)
    n = len(local[moved])
    fresh = cube_points(n, rng) if kind == "stacking" else local[moved]  # a re-observation of the object
    after_objects[moved] = (fresh, goal)
    after = _cloud(after_objects, table, classes, rng, noise)
    return Transition(before, after, moved, T, env, seed, 0, cands.astype(np.float32))


def write_synthetic_demos(directory: str | Path, env: str, seeds, meta: dict | None = None) -> list[Path]:
    out = []
    for s in seeds:
        t = make_transition(env, int(s))
        out.append(
            write_episode(
                episode_path(directory, env, int(s)), [t], {"generator": "synthetic", **(meta or {})}
            )
        )
    return out


def make_deviation_sample(env: str, seed: int) -> DeviationSample:
    """A synthetic (cloud, action, executed) triple for the MDE: the stacking scene, the action puts a
    cube above another cube with an xy offset; beyond 2 cm overhang the cube "falls" to the table."""
    from spot_maniskill.learning.mde import labelled_sample, mde_labels_for

    rng = np.random.default_rng(10_000_000 + seed)
    poses, local, table, moved, _, _, _ = stacking_scene(rng)
    objects = {i: (local[i], poses[i]) for i in poses}
    start = _cloud(objects, table, BLOCK_CLASSES, rng, 0.001)

    def free_top(i):
        return not any(
            poses[j][2, 3] > poses[i][2, 3] + 0.01
            and np.linalg.norm(poses[j][:2, 3] - poses[i][:2, 3]) < 0.03
            for j in poses
        )

    supports = [i for i in poses if i != moved and free_top(i)]
    sup = poses[supports[int(rng.integers(len(supports)))]]
    r = rng.uniform(0, 0.045)
    a = rng.uniform(-np.pi, np.pi)
    target = sup[:3, 3] + np.array([r * np.cos(a), r * np.sin(a), CUBE])
    goal = _pose(target, se3.yaw_of(sup))
    T = goal @ se3.invert(poses[moved])
    if r < 0.02:
        executed_pose = goal
    else:  # falls off the overhanging side and lands on the table
        land = sup[:3, 3] + np.array([np.cos(a), np.sin(a), 0.0]) * (0.06 + rng.uniform(0, 0.02))
        executed_pose = _pose([land[0], land[1], CUBE / 2], rng.uniform(-np.pi, np.pi))
    ex_objects = dict(objects)
    ex_objects[moved] = (local[moved], executed_pose)
    executed = _cloud(ex_objects, table, BLOCK_CLASSES, rng, 0.001)
    return labelled_sample(start, executed, moved, T, mde_labels_for(env).eps, env, seed)


def write_synthetic_mde(directory: str | Path, env: str, seeds) -> list[Path]:
    return [
        write_mde_episode(episode_path(directory, env, int(s), "mde"), [make_deviation_sample(env, int(s))])
        for s in seeds
    ]
