"""SpotConstrainedPacking-v1: put four blocks of random sizes on a small shelf (SPOT's constrained packing,
after Points2Plans' cupboard task).

Besides the env, this module holds the geometry the benchmarks need without a simulator: the size and
table-pose sampler (`sample_packing_scene`), the deterministic back-to-front packer that proves every
sampled size set fits (`pack_rows`), the P2P "placement blocked by an already-placed block" check
(`placements_blocked`), the "already-placed blocks undisturbed" check (`disturbed_objects`) and the scene
suite generator (`generate_suite`).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.actor import Actor

import spot_maniskill.assets
from spot_maniskill import se3
from spot_maniskill.cloud import SHELF_ID
from spot_maniskill.scene import Scene, SceneError, SceneObject
from spot_maniskill.tasks.base import SpotRearrangementEnv, boxes_overlap
from spot_maniskill.tasks.constrained_packing.config import (
    BLOCK_CLASS,
    ENV_ID,
    ConstrainedPackingConfig,
    PackingLayoutConfig,
)
from spot_maniskill.tasks.constrained_packing.shelf import ShelfConfig, build_shelf

BLOCK_COLORS = (
    (0.89, 0.29, 0.26, 1.0),  # red
    (0.35, 0.63, 0.31, 1.0),  # green
    (0.31, 0.47, 0.78, 1.0),  # blue
    (0.95, 0.77, 0.20, 1.0),  # yellow
    (0.60, 0.38, 0.72, 1.0),  # purple (only with n_blocks > 4)
    (0.96, 0.55, 0.20, 1.0),  # orange
)
"""Colour of block id i (distinct per id)."""

SAMPLERS = ("random", "goal")
SUITE_DIR = Path(spot_maniskill.assets.__file__).parent / "scenes" / "constrained_packing"
SUITE_SEEDS = (0, 1, 2, 3, 4)
"""Seeds of the shipped benchmark scenes ``000.json``..``004.json`` (the paper: 5 scenes x 100 seeds)."""
GOAL_SEEDS = (100, 101, 102)
"""Seeds of the shipped packed (goal) scenes ``goal_000.json``.. used by the tests."""


# --- geometry (no simulator) --------------------------------------------------------------------------
def grasp_side(size: Sequence[float]) -> float:
    """The shorter horizontal extent: what the fingers close on."""
    return float(min(size[0], size[1]))


def pack_rows(
    sizes: Sequence[Sequence[float]], shelf: ShelfConfig, layout: PackingLayoutConfig = PackingLayoutConfig()
) -> dict | None:
    """Deterministic back-to-front row packing of blocks on the free board, or None if they do not fit.

    Blocks go in rows of ``layout.row_size`` (back row first, against the back wall's finger gap), each
    block turned so its grasp side lies along x; the rows' blocks are pushed to the side walls. All
    assignments of blocks to slots are tried; those whose rows grow in height towards the front
    (`PackingLayoutConfig.height_allowance`) are preferred, then the most slack (ties: the first).
    Returns ``{"poses": [7-D pose per block], "rows": [[ids back->front]], "slack": m, "ratio": r,
    "height_ordered": bool}``.
    """
    n = len(sizes)
    depth = [grasp_side(s) for s in sizes]  # along world x once placed
    width = [float(max(s[0], s[1])) for s in sizes]  # along world y
    lo, hi = shelf.board_min_xy, shelf.board_max_xy
    height = [float(s[2]) for s in sizes]
    best, best_score = None, (False, -np.inf)
    for perm in itertools.permutations(range(n)):
        rows = [perm[k : k + layout.row_size] for k in range(0, n, layout.row_size)]
        need_x = (
            sum(max(depth[i] for i in r) for r in rows) + layout.finger_gap * len(rows) + layout.front_margin
        )
        need_y = max(sum(width[i] for i in r) + layout.side_gap * (len(r) + 1) for r in rows)
        slack = min(shelf.board_depth - need_x, shelf.board_width - need_y)
        ordered = all(
            max(height[i] for i in a) <= min(height[i] for i in b) + layout.height_allowance
            for a, b in zip(rows[:-1], rows[1:])
        )
        score = (ordered, slack)
        if slack >= 0 and (score[0], score[1] - 1e-12) > best_score:
            best, best_score = rows, score
    if best is None:
        return None
    best_ordered, best_slack = best_score
    poses: list[list[float] | None] = [None] * n
    back_face = hi[0]
    for row in best:
        back_face -= layout.finger_gap
        for k, i in enumerate(row):
            x = back_face - 0.5 * depth[i]
            if k % 2 == 0:  # alternate: against the left wall, then against the right wall
                y = (
                    hi[1]
                    - layout.side_gap
                    - 0.5 * width[i]
                    - sum(width[j] + layout.side_gap for j in row[:k:2])
                )
            else:
                y = (
                    lo[1]
                    + layout.side_gap
                    + 0.5 * width[i]
                    + sum(width[j] + layout.side_gap for j in row[1:k:2])
                )
            yaw = 0.5 * np.pi if sizes[i][0] >= sizes[i][1] else 0.0  # grasp side along world x
            z = shelf.board_top + 0.5 * sizes[i][2]
            poses[i] = [float(x), float(y), float(z), *map(float, se3.yaw_quat(yaw))]
        back_face -= max(depth[i] for i in row)
    ratio = sum(s[0] * s[1] for s in sizes) / shelf.board_area
    return {
        "poses": poses,
        "rows": [list(r) for r in best],
        "slack": float(best_slack),
        "ratio": float(ratio),
        "height_ordered": bool(best_ordered),
    }


def sample_block_sizes(
    cfg: ConstrainedPackingConfig, shelf: ShelfConfig, rng: np.random.Generator
) -> tuple[list[tuple[float, float, float]], dict]:
    """Block sizes uniform in the config's ranges, resampled until `pack_rows` packs them."""
    ranges = np.array([cfg.size_x_range, cfg.size_y_range, cfg.size_z_range])
    for _ in range(cfg.max_size_tries):
        sizes = [
            tuple(float(v) for v in rng.uniform(ranges[:, 0], ranges[:, 1])) for _ in range(cfg.n_blocks)
        ]
        packing = pack_rows(sizes, shelf, cfg.layout)
        if packing is not None:
            return sizes, packing
    raise RuntimeError(
        f"no packable size set in {cfg.max_size_tries} draws: the board is too small for the ranges"
    )


def footprint_radius(size: Sequence[float]) -> float:
    return 0.5 * float(np.hypot(size[0], size[1]))


def sample_table_poses(
    sizes: Sequence[Sequence[float]], cfg: ConstrainedPackingConfig, rng: np.random.Generator
) -> list[list[float]]:
    """Random upright poses on the table beside the shelf: either side, random yaw, bounding circles apart."""
    for _ in range(cfg.max_pose_tries):
        placed: list[tuple[np.ndarray, float]] = []
        poses = []
        for s in sizes:
            r = footprint_radius(s)
            for _ in range(cfg.max_pose_tries):
                side = 1.0 if rng.random() < 0.5 else -1.0
                xy = np.array([rng.uniform(*cfg.table_x_range), side * rng.uniform(*cfg.table_abs_y_range)])
                if all(np.linalg.norm(xy - c) >= r + rc + cfg.table_clearance for c, rc in placed):
                    break
            else:
                break
            placed.append((xy, r))
            q = se3.yaw_quat(rng.uniform(0.0, 2.0 * np.pi))
            poses.append([float(xy[0]), float(xy[1]), 0.5 * float(s[2]), *map(float, q)])
        if len(poses) == len(sizes):
            return poses
    raise RuntimeError(
        "could not place the blocks on the table; widen table_*_range or lower table_clearance"
    )


def sample_packing_scene(
    cfg: ConstrainedPackingConfig,
    shelf: ShelfConfig,
    rng: np.random.Generator,
    sampler: str = "random",
    geometry: tuple[SceneObject, ...] | None = None,
    env_id: str = ENV_ID,
) -> Scene:
    """A scene: sizes (drawn, or kept from ``geometry``) and poses (``"random"``: on the table; ``"goal"``:
    packed on the shelf by `pack_rows`). ``meta["packing"]`` records the packed layout (None if the given
    geometry does not pack)."""
    if sampler not in SAMPLERS:
        raise ValueError(f"unknown sampler {sampler!r} (choose from {', '.join(SAMPLERS)})")
    if geometry is None:
        sizes, packing = sample_block_sizes(cfg, shelf, rng)
    else:
        sizes = [tuple(o.size) for o in geometry]
        packing = pack_rows(sizes, shelf, cfg.layout)
    if sampler == "goal":
        if packing is None:
            raise SceneError("sampler='goal': these block sizes do not pack on the shelf")
        poses = packing["poses"]
    else:
        poses = sample_table_poses(sizes, cfg, rng)
    objects = tuple(
        SceneObject(i, BLOCK_CLASS, tuple(s), tuple(p)) for i, (s, p) in enumerate(zip(sizes, poses))
    )
    meta = {"sampler": sampler, "packing": packing}
    # The board height is fixed furniture, known to the planner like the table height; the board's
    # extent and everything else it reads come from the points.
    goal = {"type": "shelve_all", "support": "shelf", "shelf_height": shelf.board_top}
    return Scene(env_id, objects, goal, meta)


def packed_board_spot(
    block: SceneObject,
    shelved: Sequence[SceneObject],
    shelf: ShelfConfig,
    layout: PackingLayoutConfig = PackingLayoutConfig(),
    rng: np.random.Generator | None = None,
    grid: float = 0.004,
    yaw_noise_deg: float = 2.0,
) -> np.ndarray | None:
    """A packed board pose (7,) for ``block`` among the ``shelved`` blocks, or None if there is no room.

    The block is turned with its grasp side along x (as `pack_rows`), then put at the free spot furthest
    back (the back wall at +x), ties within ``grid`` broken towards a random side wall: the clearances are
    the layout's finger gap along x (behind the block and in front of the one behind) and side gap along y.
    Spots are searched on a ``grid`` (m) lattice; yaw gets N(0, ``yaw_noise_deg``) noise."""
    rng = rng if rng is not None else np.random.default_rng()
    yaw = (0.5 * np.pi if block.size[0] >= block.size[1] else 0.0) + rng.choice([0.0, np.pi])
    yaw += rng.normal(0.0, np.deg2rad(yaw_noise_deg))
    half = 0.5 * np.abs(se3.rot_z(yaw)[:2, :2]) @ np.array(block.size[:2])
    lo = shelf.board_min_xy + half + np.array([layout.front_margin, layout.side_gap])
    hi = shelf.board_max_xy - half - np.array([layout.finger_gap, layout.side_gap])
    if np.any(hi < lo):
        return None
    xs = np.arange(hi[0], lo[0] - 1e-9, -grid)
    ys = np.arange(lo[1], hi[1] + 1e-9, grid)
    cx, cy = np.meshgrid(xs, ys, indexing="ij")
    free = np.ones(cx.shape, dtype=bool)
    for o in shelved:  # footprint AABBs grown by the clearances (the blocks are shelved near 0/90 deg)
        olo, ohi = _footprint_aabb(o)
        free &= ~(
            (cx - half[0] < ohi[0] + layout.finger_gap)
            & (cx + half[0] > olo[0] - layout.finger_gap)
            & (cy - half[1] < ohi[1] + layout.side_gap)
            & (cy + half[1] > olo[1] - layout.side_gap)
        )
    if not free.any():
        return None
    back = cx[free].max()
    row = free & (cx > back - grid - 1e-9)
    y = cy[row].max() if rng.random() < 0.5 else cy[row].min()
    x = cx[row & (cy == y)].max()
    return np.array([x, y, shelf.board_top + 0.5 * block.size[2], *se3.yaw_quat(yaw)], dtype=np.float64)


def _flat_box(o: SceneObject, tall: float = 10.0) -> SceneObject:
    """The object's footprint as a tall box at z = 0 (reduces the 3-D SAT test to 2-D)."""
    yaw = float(se3.yaw_of(se3.pose_to_matrix(np.array(o.pose))))
    return SceneObject(
        o.id, o.cls, (o.size[0], o.size[1], tall), (o.pose[0], o.pose[1], 0.0, *se3.yaw_quat(yaw))
    )


def _footprint_aabb(o: SceneObject) -> tuple[np.ndarray, np.ndarray]:
    T = se3.pose_to_matrix(np.array(o.pose))
    signs = np.array(list(itertools.product((-0.5, 0.5), repeat=3)))
    corners = se3.apply(T, signs * np.array(o.size))
    return corners[:, :2].min(axis=0), corners[:, :2].max(axis=0)


def placements_blocked(
    placed: Sequence[SceneObject], shelf: ShelfConfig, approach: str = "front", slack: float = 0.002
) -> list[bool]:
    """Points2Plans' feasibility rule: is placement k blocked by a block placed before it?

    ``placed`` lists the shelved blocks in placement order, each at its final pose. With
    ``approach="front"`` (P2P's cupboard: objects enter from the open front, -x) placement k is blocked when
    an earlier block intersects the corridor its footprint sweeps from the board's front edge to its final
    pose; this forces back-to-front ordering. With ``approach="top"`` (our roofless shelf, top-down) only an
    earlier block overlapping the final footprint blocks it. ``slack`` (m) ignores touching contact.
    """
    if approach not in ("front", "top"):
        raise ValueError(f"approach must be 'front' or 'top', got {approach!r}")
    out = []
    for k, o in enumerate(placed):
        if approach == "front":
            lo, hi = _footprint_aabb(o)
            x0 = min(float(shelf.board_min_xy[0]), float(lo[0])) - slack
            c = (0.5 * (x0 + hi[0]), 0.5 * (lo[1] + hi[1]), 0.0, 1.0, 0.0, 0.0, 0.0)
            sweep = SceneObject(-1, "corridor", (float(hi[0] - x0), float(hi[1] - lo[1]), 10.0), c)
        else:
            sweep = _flat_box(o)
        out.append(any(boxes_overlap(sweep, _flat_box(e), slack=slack) for e in placed[:k]))
    return out


def disturbed_objects(before: Scene, after: Scene, moved: int, tolerance: float = 0.01) -> list[int]:
    """Ids of objects other than ``moved`` whose position changed by more than ``tolerance`` (m) between
    two scenes (e.g. `current_scene()` before and after one pick-and-place): SPOT's "undisturbed" rule."""
    pos_b = {o.id: np.array(o.pose[:3]) for o in before.objects}
    return [
        o.id
        for o in after.objects
        if o.id != moved and o.id in pos_b and np.linalg.norm(np.array(o.pose[:3]) - pos_b[o.id]) > tolerance
    ]


def generate_suite(
    out_dir: str | Path = SUITE_DIR,
    seeds: Sequence[int] = SUITE_SEEDS,
    goal_seeds: Sequence[int] = GOAL_SEEDS,
    cfg: ConstrainedPackingConfig | None = None,
    shelf: ShelfConfig | None = None,
) -> list[Path]:
    """Write the benchmark scenes ``NNN.json`` (random, one per seed) and packed ``goal_NNN.json``
    (defaults: the env's default configs; the shipped suite is ``generate_suite()``)."""
    cfg = cfg or ConstrainedPackingConfig()
    shelf = shelf or ShelfConfig()
    out_dir = Path(out_dir)
    paths = []
    for prefix, sampler, seed_list in (("", "random", seeds), ("goal_", "goal", goal_seeds)):
        for k, seed in enumerate(seed_list):
            scene = sample_packing_scene(cfg, shelf, np.random.default_rng(seed), sampler)
            scene = Scene(scene.env_id, scene.objects, scene.goal, {**scene.meta, "seed": int(seed)})
            paths.append(scene.save(out_dir / f"{prefix}{k:03d}.json"))
    return paths


# --- the environment ----------------------------------------------------------------------------------
@register_env(ENV_ID, max_episode_steps=2500)
class SpotConstrainedPackingEnv(SpotRearrangementEnv):
    """
    **Task Description:**
    Four blocks of random sizes start on the table beside a small open shelf (a board 12 cm above the
    table with a low back wall and side walls, no roof; see `ShelfConfig`). All of them must end on the
    shelf board. The free board (16 x 18 cm) holds the four footprints (51 % of its area on average) plus
    the fingers' clearances with ~6 mm to spare, so the blocks fit only when placed with care: a first block
    in the middle leaves no room for any other, and random placements fit all four < 1 % of the time.

    **Randomizations:**
    - block sizes per axis uniform in `ConstrainedPackingConfig.size_*_range` (x 6-8 cm, y 4.5-6 cm,
      z 4-7 cm), resampled until the back-to-front packer `pack_rows` fits them (every episode is feasible;
      the packing is stored in ``scene.meta["packing"]``); sizes are geometry, so this env reconfigures on
      every reset by default (``reconfiguration_freq=1``);
    - `sampler="random"` (default): upright blocks at random yaw on the table beside the shelf
      (x in [-0.22, 0.04], |y| in [0.22, 0.33]), bounding circles 2 cm apart;
    - `sampler="goal"`: the blocks already packed on the board (for tests).

    **Success Conditions:**
    - every block rests on the free board: its lowest corner within 1 cm of the board top and its whole
      footprint inside the board rectangle (1 cm tolerance, i.e. up to 1 cm overhang at the open front);
    - no block rests on another block;
    - all blocks are static and the robot holds none of them.
    SPOT's rule also requires already-placed blocks to stay undisturbed and P2P's stricter rule that no
    placement be blocked by an earlier one; both need the execution history: see `disturbed_objects` and
    `placements_blocked`.

    Keyword arguments: ``sampler``; ``shelf_config`` / ``task_config`` (dicts of `ShelfConfig` /
    `ConstrainedPackingConfig` fields); ``reconfiguration_freq`` (default 1 here: reconfiguring costs
    ~0.2-0.5 s per reset; with 0, seeded resets keep the built sizes and draw new poses).
    """

    object_classes = (BLOCK_CLASS,)
    default_env_id = ENV_ID

    def __init__(
        self,
        *args,
        sampler: str = "random",
        shelf_config: dict | None = None,
        task_config: dict | None = None,
        reconfiguration_freq: int | None = None,
        **kwargs,
    ):
        if sampler not in SAMPLERS:
            raise ValueError(f"unknown sampler {sampler!r} (choose from {', '.join(SAMPLERS)})")
        self.sampler = sampler
        self.shelf_cfg = ShelfConfig(**(shelf_config or {}))
        task_config = dict(task_config or {})
        if isinstance(task_config.get("layout"), dict):
            task_config["layout"] = PackingLayoutConfig(**task_config["layout"])
        self.cfg = ConstrainedPackingConfig(**task_config)
        self.shelf: Actor | None = None
        if reconfiguration_freq is None:
            reconfiguration_freq = 1  # new block sizes on every seeded reset
        super().__init__(*args, reconfiguration_freq=reconfiguration_freq, **kwargs)

    def _build_fixtures(self) -> None:
        self.shelf = build_shelf(self.scene, self.shelf_cfg)

    def _build_objects(self, geometry: tuple[SceneObject, ...]) -> list[Actor]:
        blocks = [
            self._build_box(o, BLOCK_COLORS[o.id % len(BLOCK_COLORS)], f"block_{o.id}") for o in geometry
        ]
        signs = torch.tensor(list(itertools.product((-0.5, 0.5), repeat=3)), dtype=torch.float32)
        sizes = torch.tensor([o.size for o in geometry], dtype=torch.float32)
        self._corner_offsets = (sizes[:, None, :] * signs[None]).to(self.device)  # (M, 8, 3)
        return blocks

    def sample_scene(self, rng: np.random.Generator, geometry=None) -> Scene:
        return sample_packing_scene(self.cfg, self.shelf_cfg, rng, self.sampler, geometry, self.env_id)

    def validate_scene(self, scene: Scene) -> None:
        cfg = self.cfg
        if scene.env_id != self.env_id:
            raise SceneError(f"scene is for {scene.env_id!r}, not {self.env_id!r}")
        if len(scene.objects) != cfg.n_blocks:
            raise SceneError(
                f"constrained packing needs exactly {cfg.n_blocks} blocks, got {len(scene.objects)}"
            )
        for o in scene.objects:
            if min(o.size) < cfg.min_size or max(o.size) > cfg.max_size:
                raise SceneError(
                    f"object {o.id} ({o.cls}): size {list(o.size)} outside [{cfg.min_size}, {cfg.max_size}] m"
                )
            if grasp_side(o.size) > cfg.max_grasp_width:
                raise SceneError(
                    f"object {o.id} ({o.cls}): shorter horizontal side {grasp_side(o.size):.3f} m exceeds the "
                    f"gripper's {cfg.max_grasp_width} m"
                )
        super().validate_scene(scene)  # classes, ids, table bounds, block-block overlaps
        for o in scene.objects:
            for part in self.shelf_cfg.boxes():
                if self._overlap(o, part.as_scene_object()):
                    raise SceneError(f"object {o.id} ({o.cls}) overlaps the shelf ({part.name})")

    def _object_states(self, env_index: int) -> list[SceneObject]:
        poses = self.object_poses()[env_index].cpu().numpy().astype(float)
        return [SceneObject(o.id, o.cls, o.size, tuple(p)) for o, p in zip(self._geometry, poses)]

    def load_on(self, object_id: int, env_index: int = 0) -> list[int]:
        objs = self._object_states(env_index)
        a = next(o for o in objs if o.id == object_id)
        return [
            b.id
            for b in objs
            if b.id != a.id and b.pose[2] > a.pose[2] + 0.01 and boxes_overlap(_flat_box(a), _flat_box(b))
        ]

    def sample_demo_move(
        self, rng: np.random.Generator, env_index: int = 0, any_object: bool = False
    ) -> tuple[int, np.ndarray]:
        """A block with nothing on it, onto the board or the table beside the shelf (random yaw),
        rejection-sampled against the other blocks. Board moves (``demo_shelf_prob``) are packed
        (``demo_packed_prob``: a block from the table to `packed_board_spot`) or anywhere free (yaw near
        0° or 90°)."""
        poses = self.object_poses()[env_index].cpu().numpy().astype(float)
        objs = self._object_states(env_index)
        free_ids = set(self.free_object_ids(env_index))
        free = objs if any_object else [o for o in objs if o.id in free_ids]
        cfg, drop = self.cfg, 0.003
        shelved = {o.id for o in objs if abs(o.pose[2] - 0.5 * o.size[2] - self.shelf_cfg.board_top) < 0.01}
        if rng.random() < cfg.demo_shelf_prob and rng.random() < cfg.demo_packed_prob:
            # pack a block from the table onto the board
            on_table = [o for o in free if o.id not in shelved] or free
            moved = on_table[int(rng.integers(len(on_table)))]
            board = [o for o in objs if o.id in shelved and o.id != moved.id]
            pose = packed_board_spot(moved, board, self.shelf_cfg, cfg.layout, rng)
            if pose is not None:
                pose[2] += drop
                return moved.id, pose
        moved = free[int(rng.integers(len(free)))]
        others = [o for o in objs if o.id != moved.id]
        sx, sy, sz = moved.size
        lo, hi = self.shelf_cfg.board_min_xy, self.shelf_cfg.board_max_xy
        for _ in range(500):
            if rng.random() < cfg.demo_shelf_prob:
                yaw = rng.choice([0.0, np.pi / 2]) + rng.normal(0.0, np.deg2rad(4.0))
                half = 0.5 * np.abs(se3.rot_z(yaw)[:2, :2]) @ np.array([sx, sy])
                if np.any(hi - lo < 2 * half):
                    continue
                xy = rng.uniform(lo + half, hi - half)
                z = self.shelf_cfg.board_top + sz / 2 + drop
            else:
                yaw = rng.uniform(0.0, 2.0 * np.pi)
                side = 1.0 if rng.random() < 0.5 else -1.0
                xy = np.array(
                    [rng.uniform(*self.cfg.table_x_range), side * rng.uniform(*self.cfg.table_abs_y_range)]
                )
                z = sz / 2 + drop
            pose = np.array([xy[0], xy[1], z, *se3.yaw_quat(yaw)])
            candidate = SceneObject(moved.id, moved.cls, moved.size, tuple(pose))
            if not any(boxes_overlap(_flat_box(candidate), _flat_box(o), slack=-0.004) for o in others):
                return moved.id, pose
        return moved.id, poses[moved.id]  # nowhere free: leave it where it is

    def _support_segmentation(self) -> dict[int, int]:
        return {int(self.shelf.per_scene_id[0]): SHELF_ID}

    def evaluate(self):
        cfg, shelf = self.cfg, self.shelf_cfg
        pose = self.object_poses()  # (b, M, 7)
        R = quaternion_to_matrix(pose[..., 3:])  # (b, M, 3, 3)
        corners = (
            torch.einsum("bmij,mkj->bmki", R, self._corner_offsets) + pose[..., None, :3]
        )  # (b, M, 8, 3)
        bottom, top = corners[..., 2].amin(-1), corners[..., 2].amax(-1)  # (b, M)
        lo, hi = corners[..., :2].amin(-2), corners[..., :2].amax(-2)  # (b, M, 2)
        board_lo = torch.tensor(shelf.board_min_xy, dtype=lo.dtype, device=lo.device)
        board_hi = torch.tensor(shelf.board_max_xy, dtype=lo.dtype, device=lo.device)
        inside = ((lo >= board_lo - cfg.xy_tolerance) & (hi <= board_hi + cfg.xy_tolerance)).all(-1)
        on_shelf = inside & (torch.abs(bottom - shelf.board_top) < cfg.z_tolerance)
        # rests_on[b, i, j]: block i's bottom touches block j's top with overlapping footprints.
        touching = torch.abs(bottom[:, :, None] - top[:, None, :]) < cfg.z_tolerance
        overlap = (lo[:, :, None] < hi[:, None, :] - cfg.stack_overlap) & (
            lo[:, None, :] < hi[:, :, None] - cfg.stack_overlap
        )
        eye = torch.eye(pose.shape[1], dtype=torch.bool, device=pose.device)
        rests_on = touching & overlap.all(-1) & ~eye
        any_stacked = rests_on.any(-1).any(-1)
        static = self.objects_static(cfg.static_lin_thresh, cfg.static_ang_thresh)
        grasped = self.any_grasped()
        n_on_shelf = on_shelf.sum(1)
        success = (n_on_shelf == len(self.objects)) & ~any_stacked & static & ~grasped
        return {
            "success": success,
            "n_on_shelf": n_on_shelf,
            "on_shelf": on_shelf,
            "any_stacked": any_stacked,
            "is_static": static,
            "is_grasped": grasped,
        }

    def config_dict(self) -> dict:
        """The env's ``shelf_config`` and ``task_config`` kwargs as JSON-serialisable dicts."""
        return {"shelf_config": asdict(self.shelf_cfg), "task_config": asdict(self.cfg)}
