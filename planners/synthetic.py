"""Synthetic segmented clouds for planner tests, benchmarks and sanity checks of task functions.

Boxes are sampled on their visible faces (top and four sides; the bottom is never seen) on a table at
z = 0 with id TABLE_ID; block ids are red 0, green 1, blue 2. `scene_of_length` builds block-stacking
scenes whose optimal plan length (goal red-on-green-on-blue) is known by construction.
"""

from __future__ import annotations

import numpy as np

from spot_maniskill import se3
from spot_maniskill.cloud import SHELF_ID, TABLE_ID, SegmentedCloud

BLOCK = 0.05
COLOURS = ("red_block", "green_block", "blue_block")


def box_points(
    centre, size=(BLOCK, BLOCK, BLOCK), yaw: float = 0.0, per_edge: int = 8, bottom: bool = False
) -> np.ndarray:
    """Grid samples on the faces of a box (top + sides, optionally bottom), float32 (N, 3)."""
    sx, sy, sz = (np.asarray(size, dtype=float) / 2).tolist()
    u = (np.arange(per_edge) + 0.5) / per_edge * 2 - 1
    a, b = np.meshgrid(u, u, indexing="ij")
    a, b = a.ravel(), b.ravel()
    one = np.ones_like(a)
    faces = [
        np.stack([a * sx, b * sy, one * sz], 1),
        np.stack([one * sx, a * sy, b * sz], 1),
        np.stack([-one * sx, a * sy, b * sz], 1),
        np.stack([a * sx, one * sy, b * sz], 1),
        np.stack([a * sx, -one * sy, b * sz], 1),
    ]
    if bottom:
        faces.append(np.stack([a * sx, b * sy, -one * sz], 1))
    pts = np.concatenate(faces)
    pts = pts @ se3.rot_z(yaw).T + np.asarray(centre, dtype=float)
    return pts.astype(np.float32)


def table_points(z: float = 0.0, half: float = 0.25, spacing: float = 0.02) -> np.ndarray:
    g = np.arange(-half, half + 1e-9, spacing)
    x, y = np.meshgrid(g, g, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], 1).astype(np.float32)


def make_cloud(objects: list[tuple[str, np.ndarray]], table: bool = True, extra=None) -> SegmentedCloud:
    """objects: (class name, points) with ids 0, 1, ...; extra: list of (id, points) support points."""
    pts, ids, classes = [], [], {}
    for i, (name, p) in enumerate(objects):
        pts.append(p)
        ids.append(np.full(len(p), i))
        classes[i] = name
    if table:
        t = table_points()
        pts.append(t)
        ids.append(np.full(len(t), TABLE_ID))
    for sid, p in extra or []:
        pts.append(p)
        ids.append(np.full(len(p), sid))
    return SegmentedCloud(np.concatenate(pts), np.concatenate(ids), classes)


def block_scene(
    layout: dict[str, tuple[float, float, int]], yaw: dict[str, float] | None = None
) -> SegmentedCloud:
    """layout: colour -> (x, y, level); level 0 rests on the table, level 1 on a block, ...
    Ids: red 0, green 1, blue 2, then any other blocks in the layout's order."""
    yaw = yaw or {}
    objs = []
    for name in [c for c in COLOURS if c in layout] + [c for c in layout if c not in COLOURS]:
        x, y, level = layout[name]
        objs.append((name, box_points((x, y, BLOCK / 2 + level * BLOCK), yaw=yaw.get(name, 0.0))))
    return make_cloud(objs)


# Scenes with known optimal plan lengths for the goal red-on-green-on-blue (top -> bottom).
def scene_of_length(length: int, rng: np.random.Generator | None = None) -> SegmentedCloud:
    """A block-stacking scene whose optimal plan has ``length`` steps (0-4), placed at random xy/yaw if
    ``rng`` is given (else at fixed spots)."""
    spots = [(-0.1, -0.1), (0.1, 0.0), (0.0, 0.12)]
    yaws = {}
    if rng is not None:
        while True:
            spots = [tuple(rng.uniform(-0.13, 0.13, 2)) for _ in range(3)]
            if min(np.hypot(*np.subtract(a, b)) for i, a in enumerate(spots) for b in spots[i + 1 :]) > 0.1:
                break
        yaws = {n: float(rng.uniform(-0.4, 0.4)) for n in COLOURS}
    s = spots
    layouts = {
        0: {"blue_block": (*s[0], 0), "green_block": (*s[0], 1), "red_block": (*s[0], 2)},
        1: {"blue_block": (*s[0], 0), "green_block": (*s[0], 1), "red_block": (*s[1], 0)},
        2: {"blue_block": (*s[0], 0), "green_block": (*s[1], 0), "red_block": (*s[2], 0)},
        3: {"blue_block": (*s[0], 0), "red_block": (*s[0], 1), "green_block": (*s[1], 0)},
        4: {"blue_block": (*s[0], 0), "red_block": (*s[0], 1), "green_block": (*s[0], 2)},
    }
    if length in (0, 1):  # a stacked bottom block keeps its yaw; stacked ones share it
        yaws = {
            n: yaws.get("blue_block", 0.0) if n != "red_block" or length == 0 else v for n, v in yaws.items()
        }
    if length in (3, 4):
        yaws = {
            n: (yaws.get("blue_block", 0.0) if n != "green_block" or length == 4 else v)
            for n, v in yaws.items()
        }
    return block_scene(layouts[length], yaws)


def shelf_points(z: float = 0.15, x=(0.05, 0.25), y=(-0.15, 0.15), spacing: float = 0.01) -> np.ndarray:
    """A shelf board (top at ``z``) on four legs, sampled as points."""
    gx = np.arange(x[0], x[1] + 1e-9, spacing)
    gy = np.arange(y[0], y[1] + 1e-9, spacing)
    X, Y = np.meshgrid(gx, gy, indexing="ij")
    board = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], 1)
    legs = []
    for lx in x:
        for ly in y:
            h = np.arange(0.0, z, 0.02)
            legs.append(np.stack([np.full(h.size, lx), np.full(h.size, ly), h], 1))
    return np.concatenate([board, *legs]).astype(np.float32)


def packing_scene(
    on_shelf: dict[int, tuple[float, float]], on_table: dict[int, tuple[float, float]], shelf_z=0.15
):
    """Blocks ``block_<i>`` on the shelf board (top ``shelf_z``) or on the table at the given xy."""
    objs = {}
    for i, (x, y) in on_shelf.items():
        objs[i] = box_points((x, y, shelf_z + BLOCK / 2))
    for i, (x, y) in on_table.items():
        objs[i] = box_points((x, y, BLOCK / 2))
    ordered = [(f"block_{i}", objs[i]) for i in sorted(objs)]
    return make_cloud(ordered, extra=[(SHELF_ID, shelf_points(shelf_z))])


def tableware(kind: str, x: float, y: float, z0: float = 0.0) -> np.ndarray:
    size = {"plate": (0.2, 0.2, 0.02), "bowl": (0.14, 0.14, 0.06), "cup": (0.07, 0.07, 0.09)}[kind]
    return box_points((x, y, z0 + size[2] / 2), size=size, per_edge=10)
