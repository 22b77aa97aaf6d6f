from __future__ import annotations

import numpy as np
import torch
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.actor import Actor

from spot_maniskill import se3
from spot_maniskill.scene import Scene, SceneError, SceneObject
from spot_maniskill.tasks.base import NextMove, SpotRearrangementEnv, check_resting_boxes
from spot_maniskill.tasks.block_stacking import samplers as block_samplers
from spot_maniskill.tasks.block_stacking.config import (
    BLOCK_COLORS,
    ENV_ID,
    GOAL_TYPE,
    MIN_BLOCKS,
    BlockStackingConfig,
    block_classes,
    goal_stacks,
)

SAMPLERS = ("piles", "piles_shuffled", "plan_length")


@register_env(ENV_ID, max_episode_steps=2000)
class SpotBlockStackingEnv(SpotRearrangementEnv):
    """
    **Task Description:**
    5 cm cubes must end as stacks in a given order. By default three blocks (red, green, blue) in one
    stack: red on top, green in the middle, blue at the bottom (SPOT's task). `num_blocks=2..8` takes that
    many blocks of the palette (red, green, blue, yellow, purple, orange, cyan, pink), stacked in palette
    order, top first; `stack_order` gives another order of them; `num_stacks=k` splits the order into k
    stacks of near-equal height (the upper blocks form the first stack). A scene file names its own stacks.

    **Randomizations:**
    - `sampler="piles"` (default, the SPOT paper's): blocks in palette order; each block after the first
      starts a new pile with probability 0.2, else goes on the last pile; pile centres uniform in +-0.15 m
      with 0.1 m clearance in x or y; every block gets a random yaw.
    - `sampler="piles_shuffled"`: the same with the block order shuffled.
    - `sampler="plan_length"` with `plan_length=1..2(N-1)`: a symbolic state of that optimal plan length
      (exact breadth-first search over pile states), laid out with the pile rule.

    **Success Conditions:**
    - each stack's bottom block rests on the table (centre within 1 cm of half the block size);
    - each block above sits one block height higher (within 1 cm) and within 1.5 cm in xy of the one below;
    - all blocks are static and the robot holds none of them.
    """

    object_classes = tuple(BLOCK_COLORS)
    default_env_id = ENV_ID

    def __init__(
        self,
        *args,
        sampler="piles",
        plan_length=None,
        num_blocks=None,
        stack_order=None,
        num_stacks=1,
        **kwargs,
    ):
        if sampler not in SAMPLERS:
            raise ValueError(f"unknown sampler {sampler!r} (choose from {', '.join(SAMPLERS)})")
        if num_blocks is None:
            num_blocks = len(stack_order) if stack_order is not None else 3
        blocks = block_classes(num_blocks)
        order = tuple(stack_order) if stack_order is not None else blocks
        if sorted(order) != sorted(blocks):
            raise ValueError(f"stack_order must be a permutation of {list(blocks)}, got {list(order)}")
        if (
            isinstance(num_stacks, bool)
            or not isinstance(num_stacks, int)
            or not 1 <= num_stacks <= len(order)
        ):
            raise ValueError(
                f"num_stacks must be an int from 1 to num_blocks ({len(order)}), got {num_stacks!r}"
            )
        cuts = [-(-k * len(order) // num_stacks) for k in range(num_stacks + 1)]  # taller stacks first
        stacks = tuple(order[a:b] for a, b in zip(cuts[:-1], cuts[1:]))
        longest = block_samplers.max_plan_length(stacks)
        if sampler == "plan_length" and (
            isinstance(plan_length, bool)
            or not isinstance(plan_length, int)
            or not 1 <= plan_length <= longest
        ):
            raise ValueError(
                f"sampler='plan_length' needs plan_length from 1 to {longest} for these {len(order)} blocks "
                f"in {num_stacks} stack(s), got {plan_length!r}"
            )
        self.sampler = sampler
        self.plan_length = plan_length
        self.cfg = BlockStackingConfig(stacks=stacks)
        super().__init__(*args, **kwargs)

    def _build_objects(self, geometry: tuple[SceneObject, ...]) -> list[Actor]:
        return [self._build_box(o, BLOCK_COLORS[o.cls], o.cls) for o in geometry]

    def sample_scene(self, rng: np.random.Generator, geometry=None) -> Scene:
        cfg = self.cfg
        if geometry is not None and sorted(o.cls for o in geometry) != sorted(cfg.blocks):
            # the built blocks (a scene file's) differ from the configured ones: one stack of them
            classes = tuple(c for c in BLOCK_COLORS if c in {o.cls for o in geometry})
            cfg = BlockStackingConfig(stacks=(classes,))
        classes = tuple(c for c in BLOCK_COLORS if c in cfg.blocks)  # palette order
        if self.sampler == "plan_length":
            piles = block_samplers.sample_piles_with_length(cfg.stacks, self.plan_length, rng)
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
        length = block_samplers.plan_lengths(cfg.stacks)[frozenset(piles)]
        meta = {"sampler": self.sampler, "piles": [list(p) for p in piles], "plan_length": length}
        if len(cfg.stacks) == 1:
            goal = {"type": GOAL_TYPE, "order": list(cfg.stacks[0])}
        else:
            goal = {"type": GOAL_TYPE, "stacks": [list(st) for st in cfg.stacks]}
        return Scene(self.env_id, objects, goal, meta)

    def _validate_task(self, scene: Scene) -> None:
        classes = [o.cls for o in scene.objects]
        if len(set(classes)) != len(classes) or len(classes) < MIN_BLOCKS:
            raise SceneError(
                f"block stacking needs {MIN_BLOCKS} or more blocks of different colours, got {sorted(classes)}"
            )
        for o in scene.objects:
            if not np.allclose(o.size, self.cfg.block_size, atol=1e-4):
                raise SceneError(
                    f"object {o.id} ({o.cls}): blocks are {self.cfg.block_size} m cubes, got {o.size}"
                )
        goal_type = scene.goal.get("type", GOAL_TYPE)
        if goal_type != GOAL_TYPE:
            raise SceneError(f"goal.type must be {GOAL_TYPE!r}, got {goal_type!r}")
        try:
            stacks = goal_stacks(scene.goal, self.cfg.stacks)
        except ValueError as e:
            raise SceneError(str(e)) from None
        in_goal = [c for st in stacks for c in st]
        if sorted(in_goal) != sorted(classes) or any(not st for st in stacks):
            raise SceneError(
                f"the goal stacks must hold every block of the scene once ({sorted(classes)}), got "
                f"{[list(st) for st in stacks]}"
            )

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
        n = len(self._geometry)
        if not hasattr(self, "_order_idx") or self._order_idx.shape != (self.num_envs, n):
            self._order_idx = torch.zeros((self.num_envs, n), dtype=torch.long, device=self.device)
            self._support_idx = torch.full((self.num_envs, n), -1, dtype=torch.long, device=self.device)
        if not hasattr(self, "_goal_stacks"):
            self._goal_stacks: list[tuple[tuple[str, ...], ...]] = [self.cfg.stacks] * self.num_envs
        for i, s in zip(env_idx.tolist(), scenes):
            ids = {o.cls: o.id for o in s.objects}
            stacks = goal_stacks(s.goal, self.cfg.stacks)
            self._goal_stacks[i] = tuple(tuple(st) for st in stacks)
            self._order_idx[i] = torch.tensor([ids[c] for st in stacks for c in st], device=self.device)
            support = [-1] * n
            for st in stacks:
                for upper, lower in zip(st[:-1], st[1:]):
                    support[ids[upper]] = ids[lower]
            self._support_idx[i] = torch.tensor(support, device=self.device)

    def _goal_obs(self) -> dict[str, torch.Tensor]:
        """``goal_stack_order``: the object ids of the goal stacks, each top to bottom, one after the other;
        ``goal_support``: per object id, the id of the block it goes on (-1: the table)."""
        return {"goal_stack_order": self._order_idx.float(), "goal_support": self._support_idx.float()}

    def _placed(self) -> torch.Tensor:
        """(b, n) per object id: in its goal place, with every block under it in the goal in place too."""
        cfg, s = self.cfg, self.cfg.block_size
        pos = self.object_poses()[..., :3]
        b = torch.arange(self.num_envs, device=self.device)[:, None]
        support = self._support_idx
        lower = pos[b, support.clamp(min=0)]
        on_table = torch.abs(pos[..., 2] - s / 2) < cfg.z_tolerance
        on_lower = (torch.abs(pos[..., 2] - lower[..., 2] - s) < cfg.z_tolerance) & (
            torch.linalg.norm(pos[..., :2] - lower[..., :2], dim=-1) < cfg.xy_tolerance
        )
        local = torch.where(support < 0, on_table, on_lower)
        placed = local & (support < 0)
        for _ in range(support.shape[1] - 1):  # up the stacks, one level a pass
            placed = local & ((support < 0) | placed[b, support.clamp(min=0)])
        return placed

    def _next_move(self, info: dict) -> NextMove:
        """The lowest goal block not yet in place whose goal support is in place (the first such in stack
        order): onto the table where it stands (a bottom block), else onto its goal support."""
        s = self.cfg.block_size
        placed = self._placed()
        b = torch.arange(self.num_envs, device=self.device)
        support = self._support_idx
        ready = ~placed & ((support < 0) | placed[b[:, None], support.clamp(min=0)])  # one per stack at most
        first = ready[b[:, None], self._order_idx].float().argmax(dim=1)  # all placed: the first top block
        obj = self._order_idx[b, first]
        pos = self.object_poses()[..., :3]
        onto = pos[b, support[b, obj].clamp(min=0)].clone()
        onto[:, 2] += s
        on_table = pos[b, obj].clone()
        on_table[:, 2] = s / 2
        target = torch.where((support[b, obj] < 0)[:, None], on_table, onto)
        return NextMove(obj, target, placed.sum(dim=1), placed.shape[1])

    def symbolic_state(self, env_index: int = 0) -> frozenset[tuple[str, ...]] | None:
        """The blocks' piles (class names, bottom -> top) read from the simulator poses, for judging an
        episode (`moves_to_goal`); None while a block rests neither on the table nor on one block (held,
        tilted, fallen between two)."""
        cfg, s = self.cfg, self.cfg.block_size
        pos = self.object_poses()[env_index, :, :3].cpu().numpy()
        classes = [o.cls for o in self._geometry]
        below: dict[int, int | None] = {}
        for i, p in enumerate(pos):
            if abs(p[2] - s / 2) < cfg.z_tolerance:
                below[i] = None
                continue
            under = [
                j
                for j, q in enumerate(pos)
                if j != i and abs(p[2] - q[2] - s) < cfg.z_tolerance and np.linalg.norm(p[:2] - q[:2]) < s / 2
            ]
            if len(under) != 1:
                return None
            below[i] = under[0]
        above = {j: i for i, j in below.items() if j is not None}
        if len(above) != sum(j is not None for j in below.values()):
            return None  # two blocks on one
        piles = []
        for i in (i for i, j in below.items() if j is None):
            pile = [i]
            while pile[-1] in above:
                pile.append(above[pile[-1]])
            piles.append(tuple(classes[k] for k in pile))
        if sum(map(len, piles)) != len(pos):
            return None
        return frozenset(piles)

    def moves_to_goal(self, env_index: int = 0) -> int | None:
        """The moves an optimal plan needs from the blocks' `symbolic_state` to the episode's goal stacks
        (for judging an episode's progress: it reads the simulator poses); None while that state is None."""
        state = self.symbolic_state(env_index)
        return None if state is None else block_samplers.plan_lengths(self._goal_stacks[env_index])[state]

    def evaluate(self):
        placed = self._placed()
        static = self.objects_static()
        grasped = self.any_grasped()
        n_placed = placed.sum(dim=1)
        success = placed.all(dim=1) & static & ~grasped
        return {"success": success, "blocks_placed": n_placed, "is_static": static, "is_grasped": grasped}
