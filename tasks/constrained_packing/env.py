"""SpotConstrainedPacking-v1: put four blocks of random sizes on a small shelf (SPOT's constrained packing,
after Points2Plans' cupboard task).

The simulator-free parts live beside it: the scene sampler (`samplers.py`), the board packer
(`packing.py`), the footprint rules (`layout.py`) and the shipped scenes (`suites.py`).
"""

from __future__ import annotations

import itertools
from dataclasses import asdict

import numpy as np
import torch
from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.actor import Actor

from spot_maniskill import se3
from spot_maniskill.cloud import SHELF_ID
from spot_maniskill.scene import Scene, SceneError, SceneObject
from spot_maniskill.tasks.base import NextMove, SpotRearrangementEnv, boxes_overlap, check_resting_boxes
from spot_maniskill.tasks.constrained_packing.config import (
    BLOCK_CLASS,
    ENV_ID,
    GOAL_TYPE,
    ConstrainedPackingConfig,
    PackingLayoutConfig,
)
from spot_maniskill.tasks.constrained_packing.layout import flat_box, grasp_side
from spot_maniskill.tasks.constrained_packing.packing import packed_board_spot
from spot_maniskill.tasks.constrained_packing.samplers import SAMPLERS, sample_packing_scene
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
      z 4-7 cm), resampled until the back-to-front packer `packing.pack_rows` fits them (every episode is
      feasible; the packing is stored in ``scene.meta["packing"]``); sizes are geometry, so this env
      reconfigures on every reset by default (``reconfiguration_freq=1``);
    - `sampler="random"` (default): upright blocks at random yaw on the table beside the shelf
      (x in [-0.22, 0.04], |y| in [0.22, 0.33]), bounding circles 2 cm apart;
    - `sampler="goal"`: the blocks already packed on the board (for tests).

    **Success Conditions:**
    - every block rests on the free board: its lowest corner within 1 cm of the board top and its whole
      footprint inside the board rectangle (1 cm tolerance, i.e. up to 1 cm overhang at the open front);
    - no block rests on another block;
    - all blocks are static and the robot holds none of them.
    SPOT's rule also requires already-placed blocks to stay undisturbed and P2P's stricter rule that no
    placement be blocked by an earlier one; both need the execution history: see
    `layout.disturbed_objects` and `layout.placements_blocked`.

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
        goal_type = scene.goal.get("type", GOAL_TYPE)
        if goal_type != GOAL_TYPE:
            raise SceneError(f"goal.type must be {GOAL_TYPE!r}, got {goal_type!r}")
        super().validate_scene(scene)  # classes, ids, table bounds, block-block overlaps, then the below

    def _validate_placement(self, scene: Scene) -> None:
        shelf = tuple(part.as_scene_object() for part in self.shelf_cfg.boxes())
        for o in scene.objects:
            for part, box in zip(self.shelf_cfg.boxes(), shelf):
                if self._overlap(o, box):
                    raise SceneError(f"object {o.id} ({o.cls}) overlaps the shelf ({part.name})")
        check_resting_boxes(scene.objects, shelf)

    def _object_states(self, env_index: int) -> list[SceneObject]:
        poses = self.object_poses()[env_index].cpu().numpy().astype(float)
        return [SceneObject(o.id, o.cls, o.size, tuple(p)) for o, p in zip(self._geometry, poses)]

    def load_on(self, object_id: int, env_index: int = 0) -> list[int]:
        objs = self._object_states(env_index)
        a = next(o for o in objs if o.id == object_id)
        return [
            b.id
            for b in objs
            if b.id != a.id and b.pose[2] > a.pose[2] + 0.01 and boxes_overlap(flat_box(a), flat_box(b))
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
            if not any(boxes_overlap(flat_box(candidate), flat_box(o), slack=-0.004) for o in others):
                return moved.id, pose
        return moved.id, poses[moved.id]  # nowhere free: leave it where it is

    def _support_segmentation(self) -> dict[int, int]:
        return {int(self.shelf.per_scene_id[0]): SHELF_ID}

    def _goal_obs(self) -> dict[str, torch.Tensor]:
        """``goal_board``: the free board every block goes onto, (x_min, y_min, x_max, y_max, top z)."""
        s = self.shelf_cfg
        board = torch.tensor([*s.board_min_xy, *s.board_max_xy, s.board_top], dtype=torch.float32)
        return {"goal_board": board.to(self.device).expand(self.num_envs, -1)}

    def _next_move(self, info: dict) -> NextMove:
        """The lowest-id block not on the board: its centre over the board's centre, resting on it."""
        s = self.shelf_cfg
        on = info["on_shelf"]
        obj = (~on).int().argmax(1)  # 0 when every block is on the board (then done = total)
        half = torch.tensor([o.size[2] / 2 for o in self._geometry], device=self.device)[obj]
        centre = torch.tensor(
            [(s.board_min_xy[0] + s.board_max_xy[0]) / 2, (s.board_min_xy[1] + s.board_max_xy[1]) / 2],
            device=self.device,
        )
        target = torch.cat([centre.expand(self.num_envs, 2), (s.board_top + half)[:, None]], 1)
        return NextMove(obj, target, info["n_on_shelf"], len(self.objects))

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
