from __future__ import annotations

import numpy as np
import torch
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.actor import Actor

from spot_maniskill import se3
from spot_maniskill.scene import Scene, SceneError, SceneObject
from spot_maniskill.tasks.base import NextMove, SpotRearrangementEnv, check_resting_boxes
from spot_maniskill.tasks.block_stacking import samplers as block_samplers
from spot_maniskill.tasks.block_stacking.config import BLOCK_COLORS, ENV_ID, GOAL_TYPE, BlockStackingConfig

SAMPLERS = ("piles", "piles_shuffled", "plan_length")


@register_env(ENV_ID, max_episode_steps=2000)
class SpotBlockStackingEnv(SpotRearrangementEnv):
    """
    **Task Description:**
    Three 5 cm cubes (red, green, blue) must end as a single stack in a given order
    (default: red on top, green in the middle, blue at the bottom).

    **Randomizations:**
    - `sampler="piles"` (default, the SPOT paper's): blocks in fixed order; each block after the first starts a
      new pile with probability 0.2, else goes on the last pile; pile centres uniform in +-0.15 m with 0.1 m
      clearance in x or y; every block gets a random yaw.
    - `sampler="piles_shuffled"`: the same with the block order shuffled.
    - `sampler="plan_length"` with `plan_length=1..4`: a symbolic state of that optimal plan length (exact BFS),
      laid out with the pile rule.

    **Success Conditions:**
    - the bottom block rests on the table (centre within 1 cm of half the block size);
    - each block above sits one block height higher (within 1 cm) and within 1.5 cm in xy of the one below;
    - all blocks are static and the robot holds none of them.
    """

    object_classes = tuple(BLOCK_COLORS)
    default_env_id = ENV_ID

    def __init__(self, *args, sampler="piles", plan_length=None, stack_order=None, **kwargs):
        if sampler not in SAMPLERS:
            raise ValueError(f"unknown sampler {sampler!r} (choose from {', '.join(SAMPLERS)})")
        if sampler == "plan_length" and plan_length not in (1, 2, 3, 4):
            raise ValueError("sampler='plan_length' needs plan_length in 1..4")
        self.sampler = sampler
        self.plan_length = plan_length
        order = tuple(stack_order) if stack_order is not None else BlockStackingConfig.stack_order
        if sorted(order) != sorted(BLOCK_COLORS):
            raise ValueError(f"stack_order must be a permutation of {list(BLOCK_COLORS)}, got {list(order)}")
        self.cfg = BlockStackingConfig(stack_order=order)
        super().__init__(*args, **kwargs)

    def _build_objects(self, geometry: tuple[SceneObject, ...]) -> list[Actor]:
        return [self._build_box(o, BLOCK_COLORS[o.cls], o.cls) for o in geometry]

    def sample_scene(self, rng: np.random.Generator, geometry=None) -> Scene:
        cfg = self.cfg
        classes = tuple(BLOCK_COLORS)
        if self.sampler == "plan_length":
            piles = block_samplers.sample_piles_with_length(cfg.stack_order, self.plan_length, rng)
            piles = sorted(piles, key=lambda p: rng.random())
        else:
            order = tuple(rng.permutation(classes)) if self.sampler == "piles_shuffled" else classes
            piles = sorted(
                block_samplers.sample_piles_paper(order, rng, cfg.p_new_pile), key=lambda p: p[0] != order[0]
            )
        centres = block_samplers.pile_centres(
            len(piles), rng, cfg.pile_centre, cfg.pile_half_range, cfg.pile_clearance
        )
        pose_of = {}
        s = cfg.block_size
        for pile, (x, y) in zip(piles, centres):
            for level, cls in enumerate(pile):
                q = se3.yaw_quat(rng.uniform(0, 2 * np.pi))
                pose_of[cls] = (float(x), float(y), s / 2 + s * level, *map(float, q))
        objects = tuple(SceneObject(i, c, (s, s, s), pose_of[c]) for i, c in enumerate(classes))
        length = block_samplers.plan_lengths(cfg.stack_order)[frozenset(piles)]
        meta = {"sampler": self.sampler, "piles": [list(p) for p in piles], "plan_length": length}
        return Scene(self.env_id, objects, {"type": GOAL_TYPE, "order": list(cfg.stack_order)}, meta)

    def _validate_task(self, scene: Scene) -> None:
        classes = sorted(o.cls for o in scene.objects)
        if classes != sorted(BLOCK_COLORS):
            raise SceneError(f"block stacking needs exactly one each of {list(BLOCK_COLORS)}, got {classes}")
        for o in scene.objects:
            if not np.allclose(o.size, self.cfg.block_size, atol=1e-4):
                raise SceneError(
                    f"object {o.id} ({o.cls}): blocks are {self.cfg.block_size} m cubes, got {o.size}"
                )
        goal_type = scene.goal.get("type", GOAL_TYPE)
        if goal_type != GOAL_TYPE:
            raise SceneError(f"goal.type must be {GOAL_TYPE!r}, got {goal_type!r}")
        order = scene.goal.get("order", list(self.cfg.stack_order))
        if sorted(order) != sorted(BLOCK_COLORS):
            raise SceneError(f"goal.order must be a permutation of {list(BLOCK_COLORS)}, got {order}")

    def _validate_placement(self, scene: Scene) -> None:
        check_resting_boxes(scene.objects)

    def load_on(self, object_id: int, env_index: int = 0) -> list[int]:
        s = self.cfg.block_size
        pos = self.object_poses()[env_index, :, :3].cpu().numpy()
        near = np.linalg.norm(pos[:, :2] - pos[object_id, :2], axis=1) < s
        above = pos[:, 2] > pos[object_id, 2] + s / 2
        return [int(j) for j in np.flatnonzero(near & above) if j != object_id]

    def sample_demo_move(
        self, rng: np.random.Generator, env_index: int = 0, any_object: bool = False
    ) -> tuple[int, np.ndarray]:
        """Move a clear block (nothing on top) onto the table or onto another clear block, random yaw."""
        s = self.cfg.block_size
        pos = self.object_poses()[env_index, :, :3].cpu().numpy()
        n = len(pos)
        clear = self.free_object_ids(env_index)
        oid = int(rng.integers(n)) if any_object else int(rng.choice(clear))
        targets = [j for j in clear if j != oid]
        yaw = rng.uniform(0, 2 * np.pi)
        drop = 0.003
        if targets and rng.random() < self.cfg.demo_p_stack:
            j = int(rng.choice(targets))
            xy = pos[j, :2] + rng.normal(0.0, self.cfg.demo_xy_noise, size=2)
            z = pos[j, 2] + s + drop
        else:
            others = [pos[j, :2] for j in range(n) if j != oid]
            for _ in range(1000):
                xy = np.array(self.cfg.pile_centre) + rng.uniform(-1, 1, size=2) * self.cfg.pile_half_range
                if all(np.linalg.norm(xy - o) > self.cfg.demo_clearance * s for o in others):
                    break
            z = s / 2 + drop
        return oid, np.array([xy[0], xy[1], z, *se3.yaw_quat(yaw)])

    def _on_episode_scenes(self, env_idx: torch.Tensor, scenes: list[Scene]) -> None:
        if not hasattr(self, "_order_idx") or len(self._order_idx) != self.num_envs:
            self._order_idx = torch.zeros((self.num_envs, 3), dtype=torch.long, device=self.device)
        for i, s in zip(env_idx.tolist(), scenes):
            ids = {o.cls: o.id for o in s.objects}
            order = s.goal.get("order", list(self.cfg.stack_order))
            self._order_idx[i] = torch.tensor([ids[c] for c in order], device=self.device)

    def _goal_obs(self) -> dict[str, torch.Tensor]:
        """``goal_stack_order``: the object ids of the goal stack, top to bottom."""
        return {"goal_stack_order": self._order_idx.float()}

    def _next_move(self, info: dict) -> NextMove:
        """The lowest block of the goal stack not yet in place: onto the table where it stands (the
        bottom), else onto the block below it in the goal."""
        s = self.cfg.block_size
        placed = info["blocks_placed"].long()  # bottom, then middle, then top
        b = torch.arange(self.num_envs, device=self.device)
        k = (2 - placed).clamp(min=0)  # index into the order, top first
        obj = self._order_idx[b, k]
        pos = self.object_poses()[..., :3]
        onto = pos[b, self._order_idx[b, (k + 1).clamp(max=2)]].clone()  # the goal block below
        onto[:, 2] += s
        on_table = pos[b, obj].clone()
        on_table[:, 2] = s / 2
        target = torch.where((k == 2)[:, None], on_table, onto)
        return NextMove(obj, target, placed.clamp(max=3), 3)

    def evaluate(self):
        cfg = self.cfg
        pos = self.object_poses()[..., :3]  # (b, 3, 3)
        stack = torch.gather(pos, 1, self._order_idx[:, :, None].expand(-1, -1, 3))  # top, mid, bottom
        top, mid, bottom = stack[:, 0], stack[:, 1], stack[:, 2]
        s = cfg.block_size
        bottom_on_table = torch.abs(bottom[:, 2] - s / 2) < cfg.z_tolerance

        def on(upper, lower):
            dz = torch.abs(upper[:, 2] - lower[:, 2] - s) < cfg.z_tolerance
            dxy = torch.linalg.norm(upper[:, :2] - lower[:, :2], axis=1) < cfg.xy_tolerance
            return dz & dxy

        mid_on_bottom = on(mid, bottom)
        top_on_mid = on(top, mid)
        static = self.objects_static()
        grasped = self.any_grasped()
        n_placed = bottom_on_table.int() + (bottom_on_table & mid_on_bottom).int()
        n_placed = n_placed + (bottom_on_table & mid_on_bottom & top_on_mid).int()
        success = (n_placed == 3) & static & ~grasped
        return {"success": success, "blocks_placed": n_placed, "is_static": static, "is_grasped": grasped}
