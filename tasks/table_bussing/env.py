from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

import numpy as np
import sapien
import torch
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.actor import Actor
from mani_skill.utils.structs.types import SceneConfig, SimConfig

from spot_maniskill import se3
from spot_maniskill.scene import Scene, SceneError, SceneObject
from spot_maniskill.tasks.base import (
    DEFAULT_CAMERAS,
    CameraSpec,
    NextMove,
    SpotRearrangementEnv,
    boxes_overlap,
)
from spot_maniskill.tasks.table_bussing import samplers as bussing_samplers
from spot_maniskill.tasks.table_bussing.config import (
    ENV_ID,
    GOAL_TYPE,
    PLAN_LENGTHS,
    SAMPLERS,
    VARIANTS,
    TableBussingConfig,
)
from spot_maniskill.tasks.table_bussing.rules import ACCEPTS
from spot_maniskill.tasks.table_bussing.tableware import (
    TABLEWARE,
    TablewareSpec,
    build_tableware,
    columns_intersect,
    rest_offset,
)

LOW_CAMERA = CameraSpec("cam_front_low", (0.65, 0.0, 0.2), (-0.05, 0.0, 0.03))
"""Third camera, low on the +x side: sees under plates lying on bowls (with the default pair alone a bowl
under a plate kept as few as 17-60 points; with it >= 500 in every symbolic state)."""


@register_env(ENV_ID, max_episode_steps=3000)
class SpotTableBussingEnv(SpotRearrangementEnv):
    """
    **Task Description:**
    Bus the table: stack all tableware on one reference plate (default: the lowest-id plate; the scene's
    ``goal.reference`` names it). Two variants as in SPOT's real-world experiments:
    ``variant="two_plates"`` (2 plates, a bowl, a cup) and ``variant="two_bowls"`` (a plate, 2 bowls, a cup),
    and a larger set, ``variant="seven_dishes"`` (3 plates, 2 bowls, 2 cups; the cups stack, one resting on
    the other's rim).
    Dishes are procedural revolved solids with a 2-2.5 cm vertical lip for top-down rim grasps
    (`spot_maniskill.tasks.tableware`).

    **Randomizations:**
    - a symbolic state (towers of nested/stacked dishes: cup in bowl, bowl in bowl, bowl/cup/plate on plate,
      plate lying on a bowl, cup on cup) is drawn from `bussing_samplers`: ``sampler="random"`` (default)
      uniformly among states whose optimal plan length is 2..5 (2..12 for seven dishes),
      ``sampler="plan_length"`` with ``plan_length`` in that range among states of exactly that length (exact BFS; one move = pick a free object, put it on the table or on/in
      an object that accepts it);
    - tower axes uniform in x in [-0.25, 0.15], |y| <= 0.25 with 1 cm between rims; every object gets a
      random yaw; heights are the computed rest heights, so nothing drops at reset.

    **Success Conditions:**
    - the reference plate stands on the table;
    - every other object's bbox-centre xy is within 6 cm (plates, bowls) or 9 cm (cups) of the reference
      plate's, and its foot is not below the reference plate's floor top (minus 3 mm), i.e. it is on it;
    - all objects are static and the robot holds none of them.
    """

    object_classes = tuple(TABLEWARE)
    default_env_id = ENV_ID
    cameras = DEFAULT_CAMERAS + (LOW_CAMERA,)

    def __init__(self, *args, variant="two_plates", sampler="random", plan_length=None, **kwargs):
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r} (choose from {', '.join(VARIANTS)})")
        if sampler not in SAMPLERS:
            raise ValueError(f"unknown sampler {sampler!r} (choose from {', '.join(SAMPLERS)})")
        if sampler == "plan_length" and plan_length not in PLAN_LENGTHS[variant]:
            raise ValueError(
                f"sampler='plan_length' needs plan_length in {list(PLAN_LENGTHS[variant])} for variant {variant!r}"
            )
        self.variant = variant
        self.sampler = sampler
        self.plan_length = plan_length
        self.cfg = TableBussingConfig()
        super().__init__(*args, **kwargs)

    @property
    def _default_sim_config(self) -> SimConfig:
        return SimConfig(scene_config=SceneConfig(contact_offset=self.cfg.contact_offset))

    def _build_objects(self, geometry: tuple[SceneObject, ...]) -> list[Actor]:
        cfg = self.cfg
        objects = []
        for o in geometry:
            spec = TABLEWARE[o.cls]
            park = sapien.Pose(p=[cfg.park_spacing * (o.id - 1), cfg.park_y, spec.height / 2])
            objects.append(build_tableware(self.scene, spec, f"{o.cls}_{o.id}", park, self.textured))
        specs = [TABLEWARE[o.cls] for o in geometry]
        self._half_height = torch.tensor([s.height / 2 for s in specs], device=self.device)
        self._floor_top = torch.tensor([s.floor_thickness for s in specs], device=self.device)
        self._xy_tol = torch.tensor([cfg.xy_tolerance[s.name] for s in specs], device=self.device)
        return objects

    # --- scenes ----------------------------------------------------------------------------------
    def sample_scene(
        self,
        rng: np.random.Generator,
        geometry: tuple[SceneObject, ...] | None = None,
        plan_length: int | None = None,
    ) -> Scene:
        """Draw a scene; ``plan_length`` overrides the env's sampler (used by `write_suite`)."""
        classes = tuple(o.cls for o in geometry) if geometry is not None else VARIANTS[self.variant]
        reference = classes.index("plate")
        if plan_length is None and self.sampler == "plan_length":
            plan_length = self.plan_length
        variant = next(v for v, want in VARIANTS.items() if Counter(want) == Counter(classes))
        lengths = (
            (plan_length,) if plan_length is not None else self.cfg.random_lengths or PLAN_LENGTHS[variant]
        )
        towers, length = bussing_samplers.sample_state(classes, reference, lengths, rng)
        towers = sorted(towers, key=lambda t: rng.random())
        poses = self.layout_towers(towers, classes, rng)
        objects = tuple(SceneObject(i, c, TABLEWARE[c].size, poses[i]) for i, c in enumerate(classes))
        meta = {
            "sampler": "plan_length" if plan_length is not None else self.sampler,
            "variant": self.variant,
            "towers": [list(t) for t in towers],
            "plan_length": length,
        }
        return Scene(self.env_id, objects, {"type": GOAL_TYPE, "reference": reference}, meta)

    def layout_towers(
        self, towers: list[tuple[int, ...]], classes: tuple[str, ...], rng: np.random.Generator
    ) -> dict[int, tuple[float, ...]]:
        """Poses for symbolic towers: coaxial, each object at its rest height on everything below it."""
        cfg = self.cfg
        radii = [max(TABLEWARE[classes[i]].outer_radius for i in t) for t in towers]
        centres = bussing_samplers.disc_centres(radii, rng, cfg.spawn_x, cfg.spawn_y, cfg.spawn_clearance)
        poses = {}
        for tower, (x, y) in zip(towers, centres):
            feet: list[tuple[TablewareSpec, float]] = []
            for i in tower:
                spec = TABLEWARE[classes[i]]
                foot = max([0.0] + [z + rest_offset(spec, lower) + cfg.rest_gap for lower, z in feet])
                q = se3.yaw_quat(rng.uniform(0.0, 2 * np.pi))
                poses[i] = (float(x), float(y), foot + spec.height / 2, *map(float, q))
                feet.append((spec, foot))
        return poses

    def validate_scene(self, scene: Scene) -> None:
        for o in scene.objects:  # before the overlap test, which relies on the class geometry
            if o.cls in TABLEWARE and not np.allclose(o.size, TABLEWARE[o.cls].size, atol=1e-4):
                raise SceneError(
                    f"object {o.id} ({o.cls}): size must be {list(TABLEWARE[o.cls].size)}, got {list(o.size)}"
                )
        super().validate_scene(scene)
        classes = [o.cls for o in scene.objects]
        matching = [v for v, want in VARIANTS.items() if Counter(classes) == Counter(want)]
        if not matching:
            have = ", ".join(f"{n} {c}" for c, n in sorted(Counter(classes).items()))
            need = "; ".join(
                f"{v}: " + ", ".join(f"{n} {c}" for c, n in sorted(Counter(w).items()))
                for v, w in VARIANTS.items()
            )
            raise SceneError(f"the scene has {have}, which matches no variant ({need})")
        goal_type = scene.goal.get("type", GOAL_TYPE)
        if goal_type != GOAL_TYPE:
            raise SceneError(f"goal.type must be {GOAL_TYPE!r}, got {goal_type!r}")
        ref = scene.goal.get("reference", classes.index("plate"))
        if not isinstance(ref, int) or not 0 <= ref < len(classes) or classes[ref] != "plate":
            raise SceneError(f"goal.reference must be the id of a plate, got {ref!r}")
        self._check_supported(scene)
        # A scene of the other variant is other geometry: the base reconfigures, and later seeded resets
        # keep sampling this variant.
        self.variant = matching[0]

    def _check_supported(self, scene: Scene) -> None:
        """Reject upright objects floating above whatever is below them (table or another dish)."""
        cfg = self.cfg
        upright = [o for o in scene.objects if self._tilt(o) < cfg.upright_tolerance]
        for o in upright:
            spec, foot = TABLEWARE[o.cls], self._foot(o)
            support = 0.0
            for b in upright:
                if b is o or self._foot(b)[2] >= foot[2]:
                    continue
                off = rest_offset(spec, TABLEWARE[b.cls], foot[:2] - self._foot(b)[:2])
                support = max(support, self._foot(b)[2] + off)
            if foot[2] - support > cfg.float_tolerance:
                raise SceneError(
                    f"object {o.id} ({o.cls}) floats {100 * (foot[2] - support):.1f} cm above its support"
                )

    def _overlap(self, a: SceneObject, b: SceneObject) -> bool:
        """Bounding boxes first; for two upright dishes whose boxes overlap (nested or stacked), the column
        model decides whether the solids really intersect."""
        slack = self.cfg.overlap_slack
        if not boxes_overlap(a, b, slack=slack):
            return False
        tol = self.cfg.upright_tolerance
        if self._tilt(a) >= tol or self._tilt(b) >= tol:
            return True
        return columns_intersect(TABLEWARE[a.cls], self._foot(a), TABLEWARE[b.cls], self._foot(b), slack)

    @staticmethod
    def _tilt(o: SceneObject) -> float:
        """Angle between the object's axis and the world vertical."""
        return float(np.arccos(np.clip(se3.quat_to_matrix(np.array(o.pose[3:]))[2, 2], -1.0, 1.0)))

    @staticmethod
    def _foot(o: SceneObject) -> np.ndarray:
        """Centre of the dish's foot (world frame)."""
        T = se3.pose_to_matrix(np.array(o.pose))
        return T[:3, 3] - T[:3, 2] * o.size[2] / 2

    def load_on(self, object_id: int, env_index: int = 0) -> list[int]:
        pos = self.object_poses()[env_index, :, :3].cpu().numpy().astype(float)
        specs = [TABLEWARE[o.cls] for o in self._geometry]
        feet = pos[:, 2] - np.array([sp.height / 2 for sp in specs])
        near = np.linalg.norm(pos[:, :2] - pos[object_id, :2], axis=1) < specs[object_id].outer_radius
        above = feet > feet[object_id] + 1e-3
        return [int(j) for j in np.flatnonzero(near & above) if j != object_id]

    def sample_demo_move(
        self, rng: np.random.Generator, env_index: int = 0, any_object: bool = False
    ) -> tuple[int, np.ndarray]:
        """A dish with nothing on or in it, onto/into another free dish that accepts it (centred within a
        few mm) or onto a free table spot; random yaw, placed 2 mm above its rest height."""
        cfg = self.cfg
        pos = self.object_poses()[env_index, :, :3].cpu().numpy().astype(float)
        specs = [TABLEWARE[o.cls] for o in self._geometry]
        feet = pos[:, 2] - np.array([sp.height / 2 for sp in specs])
        n = len(pos)
        free = self.free_object_ids(env_index)
        oid = int(rng.integers(n)) if any_object else int(rng.choice(free))
        spec = specs[oid]
        hosts = [j for j in free if j != oid and (self._geometry[j].cls, self._geometry[oid].cls) in ACCEPTS]
        yaw, gap = rng.uniform(0, 2 * np.pi), 0.002
        if hosts and rng.random() < 0.6:
            j = int(rng.choice(hosts))
            xy = pos[j, :2] + rng.normal(0.0, 0.004, size=2)
            foot = feet[j] + rest_offset(spec, specs[j], xy - pos[j, :2]) + gap
        else:
            others = [j for j in range(n) if j != oid]
            for _ in range(2000):
                xy = np.array([rng.uniform(*cfg.spawn_x), rng.uniform(*cfg.spawn_y)])
                if all(
                    np.linalg.norm(xy - pos[j, :2])
                    >= spec.outer_radius + specs[j].outer_radius + cfg.spawn_clearance
                    for j in others
                ):
                    break
            else:
                return oid, self.object_poses()[env_index, oid].cpu().numpy()  # no room: stay
            foot = gap
        return oid, np.array([xy[0], xy[1], foot + spec.height / 2, *se3.yaw_quat(yaw)])

    def _on_episode_scenes(self, env_idx: torch.Tensor, scenes: list[Scene]) -> None:
        if not hasattr(self, "_ref_idx") or len(self._ref_idx) != self.num_envs:
            self._ref_idx = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        refs = [s.goal.get("reference", [o.cls for o in s.objects].index("plate")) for s in scenes]
        self._ref_idx[env_idx.to(self.device)] = torch.tensor(refs, dtype=torch.long, device=self.device)

    def _goal_obs(self) -> dict[str, torch.Tensor]:
        """``goal_reference``: one-hot over the objects, the plate everything goes onto."""
        one_hot = torch.nn.functional.one_hot(self._ref_idx, len(self.objects))
        return {"goal_reference": one_hot.float()}

    def _next_move(self, info: dict) -> NextMove:
        """The reference plate down onto the table if it is not there, else the lowest-id dish not on it,
        onto the floor of the top dish of the reference's tower."""
        pos = self.object_poses()[..., :3]
        b = torch.arange(self.num_envs, device=self.device)
        ref, on_ref = self._ref_idx, info["on_reference"]
        feet = pos[..., 2] - self._half_height[None]
        tower = on_ref | (torch.arange(len(self.objects), device=self.device)[None] == ref[:, None])
        top = feet.masked_fill(~tower, -torch.inf).argmax(1)  # the tower's highest dish
        dish = (~tower).int().argmax(1)
        obj = torch.where(info["reference_on_table"], dish, ref)
        z_onto = feet[b, top] + self._floor_top[top] + self._half_height[obj]
        z = torch.where(info["reference_on_table"], z_onto, self._half_height[ref])
        target = torch.cat([pos[b, ref, :2], z[:, None]], 1)
        done = info["objects_on_reference"] + info["reference_on_table"].long()
        return NextMove(obj, target, done, len(self.objects))

    # --- success ---------------------------------------------------------------------------------
    def evaluate(self):
        cfg = self.cfg
        pos = self.object_poses()[..., :3]  # (b, M, 3)
        b, m = pos.shape[:2]
        ref = self._ref_idx
        ref_pos = pos[torch.arange(b, device=self.device), ref]  # (b, 3)
        feet = pos[..., 2] - self._half_height[None]  # (b, M)
        ref_foot = feet.gather(1, ref[:, None])[:, 0]
        ref_floor = ref_foot + self._floor_top[ref]
        dxy = torch.linalg.norm(pos[..., :2] - ref_pos[:, None, :2], axis=2)
        is_ref = torch.arange(m, device=self.device)[None] == ref[:, None]
        on_ref = (dxy < self._xy_tol[None]) & (feet >= ref_floor[:, None] - cfg.z_tolerance) & ~is_ref
        ref_on_table = torch.abs(ref_foot) < cfg.table_tolerance
        static = self.objects_static(cfg.static_lin_thresh, cfg.static_ang_thresh)
        grasped = self.any_grasped()
        n_on_ref = on_ref.sum(1)
        success = ref_on_table & (n_on_ref == m - 1) & static & ~grasped
        return {
            "success": success,
            "on_reference": on_ref,
            "objects_on_reference": n_on_ref,
            "reference_on_table": ref_on_table,
            "is_static": static,
            "is_grasped": grasped,
        }


def write_suite(
    env, out_dir: str | Path, n: int, seed: int, lengths: tuple[int, ...] | None = None
) -> list[Path]:
    """Write ``out_dir/len{L}/NNN.json``: ``n`` scenes per optimal plan length (default: each of the
    variant's `PLAN_LENGTHS`), scene k drawn from ``default_rng([seed, variant index, L, k])``
    (reproducible), validated against the env."""
    base = env.unwrapped
    v = list(VARIANTS).index(base.variant)
    lengths = lengths or PLAN_LENGTHS[base.variant]
    paths = []
    for length in lengths:
        for k in range(n):
            scene = base.sample_scene(np.random.default_rng([seed, v, length, k]), plan_length=length)
            scene.meta["seed"] = [seed, v, length, k]
            base.validate_scene(scene)
            paths.append(scene.save(Path(out_dir) / f"len{length}" / f"{k:03d}.json"))
    return paths


def main() -> None:
    import gymnasium as gym

    import spot_maniskill.assets

    default_out = Path(spot_maniskill.assets.__file__).parent / "scenes" / "table_bussing"
    parser = argparse.ArgumentParser(
        description="Write SpotTableBussing-v1 scene suites per variant and plan length"
    )
    parser.add_argument("--out", type=Path, default=default_out)
    parser.add_argument("-n", type=int, default=5, help="scenes per plan length")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--variant", choices=list(VARIANTS), action="append", help="default: every variant")
    args = parser.parse_args()
    for variant in args.variant or VARIANTS:
        env = gym.make(ENV_ID, variant=variant, obs_mode="state", render_backend="none")
        paths = write_suite(env, args.out / variant, args.n, args.seed)
        env.close()
        print(f"{variant}: {len(paths)} scenes in {args.out / variant}")


if __name__ == "__main__":
    main()
