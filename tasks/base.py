"""Shared machinery of the SPOT rearrangement tasks: Panda on ManiSkill's table, two static cameras on the
+x side, movable objects with stable ids, and episodes described by `Scene` files.

Every episode is a `Scene`: either passed in with ``env.reset(options={"scene": ...})`` (a `Scene`, its dict,
its JSON text or a scene file's path) or drawn by the task's sampler from the episode RNG. Objects are
numbered 0..M-1 in build order; that id is what the segmented point cloud (`spot_maniskill.observation`) and
the planner call the object. Geometry (classes and sizes) is fixed when the scene is built; a scene file with
other geometry triggers a reconfigure.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import sapien
import torch
import trimesh
from mani_skill.agents.robots import Panda
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import common, sapien_utils
from mani_skill.utils.building import actors
from mani_skill.utils.scene_builder.table import TableSceneBuilder
from mani_skill.utils.structs.actor import Actor
from mani_skill.utils.structs.pose import Pose

from spot_maniskill import se3
from spot_maniskill.cloud import TABLE_ID
from spot_maniskill.robot import OBSERVE_QPOS, PANDA_BASE
from spot_maniskill.scene import Scene, SceneError, SceneObject, as_scene
from spot_maniskill.tasks.texture import add_speckle


@dataclass(frozen=True)
class CameraSpec:
    """A static look-at camera; the default pair mirrors the original SPOT setup (both on +x, robot on -x):
    0.8 m from the target at 40 deg pitch, yaw +-45 deg, 60 deg vertical field of view."""

    uid: str
    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    fov: float = np.deg2rad(60.0)


DEFAULT_CAMERAS = (
    CameraSpec("cam_left", (0.433, 0.433, 0.564), (0.0, 0.0, 0.05)),
    CameraSpec("cam_right", (0.433, -0.433, 0.564), (0.0, 0.0, 0.05)),
)


MOVE_REWARD = 5.0
"""Dense reward per move done; within a move reaching, grasping and carrying give at most 3."""


@dataclass
class NextMove:
    """What the dense reward leads to next, per env: the object's index ``obj`` (b,), where its centre
    should go, ``target`` (b, 3), how many of the task's ``total`` moves are done, ``done`` (b,)."""

    obj: torch.Tensor
    target: torch.Tensor
    done: torch.Tensor
    total: int


class SpotRearrangementEnv(BaseEnv):
    """Base class; subclasses implement `_build_objects`, `sample_scene`, `validate_scene` and `evaluate`."""

    SUPPORTED_ROBOTS = ["panda"]
    SUPPORTED_REWARD_MODES = ("sparse", "dense", "normalized_dense", "none")
    agent: Panda
    cameras: tuple[CameraSpec, ...] = DEFAULT_CAMERAS
    camera_resolution: int = 256
    """Per-camera width and height of the sensor images (pixels)."""

    def __init__(self, *args, robot_uids="panda", robot_init_qpos_noise=0.02, textured=False, **kwargs):
        name = self.default_env_id or type(self).__name__
        if robot_uids not in self.SUPPORTED_ROBOTS:
            raise ValueError(
                f"{name} supports robot_uids {', '.join(map(repr, self.SUPPORTED_ROBOTS))} only (got "
                f"{robot_uids!r}): its cameras, grasps and motion planner are set up for the Panda"
            )
        reward_mode = kwargs.get("reward_mode")
        supported = self.SUPPORTED_REWARD_MODES
        if not self.has_dense_reward:  # a task without `_next_move` has no dense reward
            supported = tuple(m for m in supported if "dense" not in m)
        if reward_mode is not None and reward_mode not in supported:
            raise ValueError(
                f"{name} supports reward_mode {', '.join(map(repr, supported))} (got {reward_mode!r})"
            )
        self.robot_init_qpos_noise = robot_init_qpos_noise
        self.textured = bool(textured)
        """Objects printed with a speckle of dots (`tasks.texture`): visual only."""
        self.objects: list[Actor] = []
        self._geometry: tuple[SceneObject, ...] = ()
        self._scenes: list[Scene] = []
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    # --- ManiSkill hooks -------------------------------------------------------------------------
    @property
    def _default_sensor_configs(self):
        r = self.camera_resolution
        return [
            CameraConfig(c.uid, sapien_utils.look_at(c.eye, c.target), r, r, c.fov, 0.01, 10)
            for c in self.cameras
        ]

    @property
    def _default_human_render_camera_configs(self):
        # the whole arm (base at x = -0.615) and the objects' spawn area, from the front-left corner
        pose = sapien_utils.look_at([0.55, 0.85, 0.95], [-0.25, -0.05, 0.2])
        return CameraConfig("render_camera", pose, 512, 512, 0.95, 0.01, 100)

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=list(PANDA_BASE)))

    def _load_scene(self, options: dict):
        self.table_scene = TableSceneBuilder(env=self, robot_init_qpos_noise=self.robot_init_qpos_noise)
        self.table_scene.build()
        self._build_fixtures()
        scene = options.get("scene")
        if scene is None:
            scene = self.sample_scene(self._scene_rng(0))
        self._geometry = tuple(SceneObject(o.id, o.cls, o.size, (0, 0, 0, 1, 0, 0, 0)) for o in scene.objects)
        self.objects = self._build_objects(self._geometry)
        if len(self.objects) != len(self._geometry):
            raise RuntimeError("_build_objects must return one actor per scene object")

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            self.table_scene.initialize(env_idx)
            b = len(env_idx)
            qpos = torch.tensor(OBSERVE_QPOS, dtype=torch.float32).repeat(b, 1)
            qpos[:, :7] += torch.randn((b, 7)) * self.robot_init_qpos_noise
            self.agent.reset(qpos)
            given = options.get("scene")
            scenes = []
            for i in env_idx.tolist():
                scene = given if given is not None else self.sample_scene(self._scene_rng(i))
                if given is None and scene.geometry_key() != self.geometry_key():
                    # The sampler drew new geometry for a non-reconfiguring reset: keep the built objects.
                    scene = self.sample_scene(self._scene_rng(i), geometry=self._geometry)
                scenes.append(scene)
            poses = torch.tensor(
                np.array([[o.pose for o in s.objects] for s in scenes]), dtype=torch.float32
            )  # (b, M, 7)
            for j, actor in enumerate(self.objects):
                actor.set_pose(Pose.create_from_pq(p=poses[:, j, :3], q=poses[:, j, 3:]))
                actor.set_linear_velocity(torch.zeros((b, 3)))
                actor.set_angular_velocity(torch.zeros((b, 3)))
            if len(self._scenes) != self.num_envs:
                self._scenes = [scenes[0]] * self.num_envs
            for i, s in zip(env_idx.tolist(), scenes):
                self._scenes[i] = s
            if not hasattr(self, "_start_z") or self._start_z.shape != (self.num_envs, len(self.objects)):
                self._start_z = torch.zeros((self.num_envs, len(self.objects)), device=self.device)
            self._start_z[env_idx] = poses[..., 2].to(self.device)  # the dense reward's "lifted"
            self._on_episode_scenes(env_idx, scenes)

    def reset(self, seed=None, options=None):
        options = dict(options or {})
        if options.get("scene") is not None:
            scene = options["scene"]
            if isinstance(scene, str) and scene.lstrip().startswith("{"):
                # JSON text: how `spot_maniskill.run` passes the scene, so that RecordEpisode stores it intact
                # in the trajectory's reset_kwargs (it turns every list of a dict option into a numpy array).
                try:
                    scene = Scene.from_dict(json.loads(scene), source="options['scene']")
                except json.JSONDecodeError as e:
                    raise SceneError(f"options['scene']: not valid JSON ({e})") from e
            scene = as_scene(scene)
            self.validate_scene(scene)
            options["scene"] = scene
            if scene.geometry_key() != self.geometry_key():
                options["reconfigure"] = True
        return super().reset(seed=seed, options=options)

    def set_state_dict(self, state: dict, env_idx: torch.Tensor | None = None):
        """ManiSkill's restore plus the one piece of PhysX state that env states leave out, the sleep flag:
        an object stored at exactly zero velocity was asleep (PhysX zeroes a body's velocities when it falls
        asleep) and is put back to sleep. Restoring a pose wakes the body, and a woken resting stack, its
        contacts solved afresh, jiggles by up to ~1e-2 m/s in the next step: enough to fail `objects_static`
        where the recorded step passed (e.g. the last step of a ``--use-env-states`` replay)."""
        super().set_state_dict(state, env_idx)
        if self.gpu_sim_enabled:  # no sleeping bodies in GPU simulation
            return
        actor_states = state.get("actors", {})
        for actor in self.objects:
            s = actor_states.get(actor.name)
            if s is not None and not np.any(common.to_numpy(s)[..., 7:]):
                for body in actor._bodies:
                    body.put_to_sleep()

    def compute_sparse_reward(self, obs, action, info: dict) -> torch.Tensor:
        """+1 on success, -1 on failure, else 0, as float (ManiSkill's default returns the bool flag)."""
        reward = info["success"].float()
        if "fail" in info:
            reward = reward - info["fail"].float()
        return reward

    def compute_dense_reward(self, obs, action, info: dict) -> torch.Tensor:
        """Staged, in the style of ManiSkill's tasks, over the task's next move (`_next_move`, read from
        the simulator): ``MOVE_REWARD`` for every move already done, then within the next one reaching the
        object (1 − tanh 3d, up to 1: the TCP starts 30-45 cm from the next object, where ManiSkill's
        1 − tanh 5d is nearly flat), grasping it (2) and carrying its centre to the target (1 − tanh 5d);
        success gives the maximum, ``MOVE_REWARD`` × moves + 4. Objects standing on the next object are not
        accounted for: the shaping ignores what must be cleared first. Leaves this step's stages of the
        next move in ``reward_stages`` (reached: TCP within 2.5 cm; grasped; lifted 2 cm above where it
        started; placed: centre within 2 cm of the target), per env, for training logs, and the TCP-to-object
        and object-to-target distances (m) in ``reward_distances``."""
        return self._dense_reward(info)[0]

    def compute_normalized_dense_reward(self, obs, action, info: dict) -> torch.Tensor:
        """The dense reward over its maximum, in [0, 1]."""
        reward, maximum = self._dense_reward(info)
        return reward / maximum

    def _dense_reward(self, info: dict) -> tuple[torch.Tensor, float]:
        """(the dense reward (num_envs,), its maximum) of `compute_dense_reward`."""
        move = self._step_next_move(info)
        b = torch.arange(self.num_envs, device=self.device)
        pos = self.object_poses()[b, move.obj, :3]
        to_object = torch.linalg.norm(self.agent.tcp.pose.p - pos, dim=1)
        to_target = torch.linalg.norm(pos - move.target, dim=1)
        grasped = self.grasped_objects()[b, move.obj]
        self.reward_distances = {"tcp_to_object": to_object, "object_to_target": to_target}
        self.reward_stages = {
            "reached": to_object < 0.025,
            "grasped": grasped,
            "lifted": grasped & (pos[:, 2] > self._start_z[b, move.obj] + 0.02),
            "placed": to_target < 0.02,
        }
        reach, place = 1 - torch.tanh(3 * to_object), 1 - torch.tanh(5 * to_target)
        reward = MOVE_REWARD * move.done.float() + torch.where(grasped, 2 + place, reach)
        maximum = MOVE_REWARD * move.total + 4.0
        return torch.where(info["success"], torch.full_like(reward, maximum), reward), maximum

    def _next_move(self, info: dict) -> NextMove:
        """The move the dense reward leads to, from the simulator state and ``info`` (`evaluate`)."""
        raise NotImplementedError

    def _step_next_move(self, info: dict) -> NextMove:
        """`_next_move` once per step: ManiSkill's ``step`` hands the same ``info`` to the observation and
        to the reward, so the second asks for the move the first computed."""
        cached = getattr(self, "_next_move_of_info", None)
        if cached is None or cached[0] is not info:
            self._next_move_of_info = cached = (info, self._next_move(info))
        return cached[1]

    # --- task interface --------------------------------------------------------------------------
    object_classes: tuple[str, ...] = ()
    """Class names this task can build."""
    default_env_id: str = ""
    """The registered id, for scenes written by an env made without gym.make."""

    def _build_fixtures(self) -> None:
        """Static scene parts besides the table (e.g. a shelf)."""

    def _build_objects(self, geometry: tuple[SceneObject, ...]) -> list[Actor]:
        raise NotImplementedError

    def _build_box(self, o: SceneObject, color, name: str) -> Actor:
        """A dynamic box of the object's size, parked off the workspace until the episode places it."""
        park = sapien.Pose(p=[0.3 * o.id, 1.0, o.size[2] / 2])
        half = [s / 2 for s in o.size]
        if not self.textured:
            return actors.build_box(self.scene, half_sizes=half, color=color, name=name, initial_pose=park)
        builder = self.scene.create_actor_builder()  # what actors.build_box builds, plus the speckle
        builder.add_box_collision(half_size=half)
        builder.add_box_visual(half_size=half, material=sapien.render.RenderMaterial(base_color=list(color)))
        add_speckle(builder, trimesh.creation.box(extents=o.size), o.cls)
        builder.initial_pose = park
        return builder.build(name=name)

    def sample_scene(
        self, rng: np.random.Generator, geometry: tuple[SceneObject, ...] | None = None
    ) -> Scene:
        """Draw an initial scene; with ``geometry`` given, keep those classes and sizes."""
        raise NotImplementedError

    def sample_demo_move(
        self, rng: np.random.Generator, env_index: int = 0, any_object: bool = False
    ) -> tuple[int, np.ndarray]:
        """A random, physically feasible single-object move for task-agnostic demonstrations:
        (object id, target 7-D pose slightly above its resting pose). With ``any_object`` the moved object
        may carry others (their load stays behind: deviation data). Simulator state: labelling only."""
        raise NotImplementedError

    def load_on(self, object_id: int, env_index: int = 0) -> list[int]:
        """Objects resting on or in ``object_id``, directly or higher up its tower, from simulator poses:
        for demonstration and deviation labels only, never for planning."""
        raise NotImplementedError

    def free_object_ids(self, env_index: int = 0) -> list[int]:
        """Objects with nothing resting on or in them (free to be picked): labels only, never planning."""
        return [i for i in range(len(self.objects)) if not self.load_on(i, env_index)]

    def _on_episode_scenes(self, env_idx: torch.Tensor, scenes: list[Scene]) -> None:
        """Store per-episode goal data (batched tensors) from the scenes."""

    def validate_scene(self, scene: Scene) -> None:
        """Raise `SceneError` if the scene does not belong to this task or is physically impossible."""
        env_id = self.spec.id if self.spec is not None else None
        if env_id is not None and scene.env_id != env_id:
            raise SceneError(f"scene is for {scene.env_id!r}, not {env_id!r}")
        for o in scene.objects:
            if o.cls not in self.object_classes:
                raise SceneError(
                    f"object {o.id}: unknown class {o.cls!r} (known: {', '.join(self.object_classes)})"
                )
        ids = [o.id for o in scene.objects]
        if ids != list(range(len(ids))):
            raise SceneError(f"object ids must be 0..{len(ids) - 1} in order, got {ids}")
        self._validate_task(scene)
        for a in scene.objects:
            if not (-0.74 < a.pose[0] < 0.47 and -1.2 < a.pose[1] < 1.2 and -0.01 < a.pose[2] < 1.0):
                raise SceneError(f"object {a.id} ({a.cls}) is off the table at {list(a.pose[:3])}")
        for i, a in enumerate(scene.objects):
            for b in scene.objects[i + 1 :]:
                if self._overlap(a, b):
                    raise SceneError(f"objects {a.id} ({a.cls}) and {b.id} ({b.cls}) overlap")
        self._validate_placement(scene)

    def _validate_task(self, scene: Scene) -> None:
        """Task-specific checks (composition, sizes, goal), run before the geometric ones."""

    def _validate_placement(self, scene: Scene) -> None:
        """Task-specific checks of where the objects are (e.g. `check_resting_boxes`), run last."""

    def _overlap(self, a: SceneObject, b: SceneObject) -> bool:
        """Oriented-box intersection (separating axes), with 2 mm slack for resting contact."""
        return boxes_overlap(a, b, slack=0.002)

    # --- helpers ---------------------------------------------------------------------------------
    def geometry_key(self) -> tuple:
        return tuple((o.id, o.cls, tuple(round(s, 5) for s in o.size)) for o in self._geometry)

    def _scene_rng(self, env_index: int) -> np.random.Generator:
        """A numpy Generator drawn from ManiSkill's seeded episode RNG of one sub-scene."""
        return np.random.default_rng(int(self._batched_episode_rng[env_index].randint(2**31)))

    def segmentation_map(self) -> dict[int, int]:
        """Simulator segmentation id -> object id (movable >= 0, supports negative); others are dropped."""
        seg = {int(a.per_scene_id[0]): i for i, a in enumerate(self.objects)}
        seg[int(self.table_scene.table.per_scene_id[0])] = TABLE_ID
        seg.update(self._support_segmentation())
        return seg

    def _support_segmentation(self) -> dict[int, int]:
        return {}

    @property
    def object_class_names(self) -> dict[int, str]:
        return {o.id: o.cls for o in self._geometry}

    def current_scene(self, env_index: int = 0) -> Scene:
        """The episode's scene with the objects' current simulated poses (e.g. after settling)."""
        base = self._scenes[env_index]
        objects = []
        for o, actor in zip(base.objects, self.objects):
            raw = actor.pose.raw_pose[env_index].cpu().numpy().astype(float)
            objects.append(SceneObject(o.id, o.cls, o.size, tuple(raw.tolist())))
        return Scene(base.env_id, tuple(objects), dict(base.goal), dict(base.meta))

    def episode_scene(self, env_index: int = 0) -> Scene:
        """The scene this episode was reset to (sampled or given)."""
        return self._scenes[env_index]

    def objects_static(self, lin_thresh: float = 1e-2, ang_thresh: float = 0.5) -> torch.Tensor:
        """(num_envs,) True where every object is at rest."""
        flags = [a.is_static(lin_thresh=lin_thresh, ang_thresh=ang_thresh) for a in self.objects]
        return torch.stack(flags, 1).all(1)

    def any_grasped(self) -> torch.Tensor:
        """(num_envs,) True where the robot holds any object."""
        return self.grasped_objects().any(1)

    def grasped_objects(self, min_force: float = 0.5, max_angle: float = 85.0) -> torch.Tensor:
        """(num_envs, M) True where the robot grasps the object: ManiSkill's ``Panda.is_grasping`` of every
        object (both fingers pressing on it with at least ``min_force`` N, within ``max_angle`` deg of
        their closing direction). On the CPU from one pass over the scene's contacts: ``is_grasping``
        scans them all for each finger and object, which with the dishes' convex pieces costs more than
        the physics step."""
        if self.gpu_sim_enabled:
            return torch.stack([self.agent.is_grasping(a, min_force, max_angle) for a in self.objects], 1)
        links = (self.agent.finger1_link, self.agent.finger2_link)
        finger_index = {link._bodies[0].entity: f for f, link in enumerate(links)}
        object_index = {a._bodies[0].entity: j for j, a in enumerate(self.objects)}
        impulse = np.zeros((2, len(object_index), 3))
        for contact in self.scene.px.get_contacts():
            e0, e1 = contact.bodies[0].entity, contact.bodies[1].entity
            if (f := finger_index.get(e0)) is not None and (j := object_index.get(e1)) is not None:
                sign = 1.0
            elif (f := finger_index.get(e1)) is not None and (j := object_index.get(e0)) is not None:
                sign = -1.0
            else:
                continue
            impulse[f, j] += sign * np.sum([point.impulse for point in contact.points], axis=0)
        if not impulse.any():  # no finger touches an object: nothing is held
            return torch.zeros((1, len(object_index)), dtype=torch.bool, device=self.device)
        force = torch.as_tensor(impulse / self.scene.px.timestep, dtype=torch.float32, device=self.device)
        opening = torch.stack(  # each finger's direction of opening, as in `is_grasping`
            [
                links[0].pose.to_transformation_matrix()[0, :3, 1],
                -links[1].pose.to_transformation_matrix()[0, :3, 1],
            ]
        )
        angle = common.compute_angle_between(
            opening[:, None].expand_as(force).reshape(-1, 3), force.reshape(-1, 3)
        ).reshape(force.shape[:2])
        ok = (torch.linalg.norm(force, dim=-1) >= min_force) & (torch.rad2deg(angle) <= max_angle)
        return (ok[0] & ok[1])[None]

    def _get_obs_extra(self, info: dict):
        """The TCP pose always; with a state obs mode also every object's pose (M x 7, flattened in id
        order), the TCP-to-object offsets (M x 3), the task's goal (`_goal_obs`) and, for a task with a
        dense reward, the move it leads to (`_next_move`): the object as a one-hot, the TCP-to-it and it-to-target offsets,
        as ManiSkill's own tasks give ``tcp_to_obj_pos`` and ``obj_to_goal_pos``. Point-cloud and image
        modes carry no object state: that is what the planner sees."""
        obs = dict(tcp_pose=self.agent.tcp.pose.raw_pose)
        if "state" in self.obs_mode:
            poses = self.object_poses()  # (b, M, 7)
            b = torch.arange(poses.shape[0], device=self.device)
            obs.update(
                object_pose=poses.reshape(len(b), -1),
                tcp_to_object_pos=(poses[..., :3] - self.agent.tcp.pose.p[:, None]).reshape(len(b), -1),
                **self._goal_obs(),
            )
            if self.has_dense_reward:
                move = self._step_next_move(info)
                next_pos = poses[b, move.obj, :3]
                obs.update(
                    next_object=torch.nn.functional.one_hot(move.obj, poses.shape[1]).float(),
                    tcp_to_next_object_pos=next_pos - self.agent.tcp.pose.p,
                    next_object_to_target_pos=move.target - next_pos,
                )
        return obs

    @property
    def has_dense_reward(self) -> bool:
        """Whether the task defines `_next_move` (its dense reward and next-move observations)."""
        return type(self)._next_move is not SpotRearrangementEnv._next_move

    def _goal_obs(self) -> dict[str, torch.Tensor]:
        """The episode's goal as (num_envs, n) float tensors, for state observations."""
        return {}

    @property
    def env_id(self) -> str:
        """The registered id (also for an env made without gym.make)."""
        return self.spec.id if self.spec is not None else self.default_env_id

    def object_poses(self) -> torch.Tensor:
        """(num_envs, M, 7) simulator poses: for evaluation and labelling only, never for planning."""
        return torch.stack([a.pose.raw_pose for a in self.objects], dim=1)


def boxes_overlap(a: SceneObject, b: SceneObject, slack: float = 0.0) -> bool:
    """Separating-axis test for two oriented boxes given as scene objects (size = full extents)."""
    Ta, Tb = se3.pose_to_matrix(np.array(a.pose)), se3.pose_to_matrix(np.array(b.pose))
    ha = np.maximum(np.array(a.size) / 2 - slack, 1e-6)
    hb = np.maximum(np.array(b.size) / 2 - slack, 1e-6)
    Ra, Rb = Ta[:3, :3], Tb[:3, :3]
    d = Tb[:3, 3] - Ta[:3, 3]
    axes = [Ra[:, i] for i in range(3)] + [Rb[:, i] for i in range(3)]
    axes += [np.cross(Ra[:, i], Rb[:, j]) for i in range(3) for j in range(3)]
    for axis in axes:
        n = np.linalg.norm(axis)
        if n < 1e-9:
            continue
        axis = axis / n
        ra = np.sum(ha * np.abs(Ra.T @ axis))
        rb = np.sum(hb * np.abs(Rb.T @ axis))
        if abs(d @ axis) > ra + rb:
            return False
    return True


@dataclass(frozen=True)
class RestingRule:
    """How a box-shaped object must rest in a scene: a face down, on the table or on what is under it."""

    max_tilt_deg: float = 5.0
    """Largest angle between the box's nearest-vertical axis and the vertical."""
    float_tolerance: float = 0.005
    """Largest gap (m) between the box's bottom and the highest support top under it."""
    sink_tolerance: float = 0.002
    """Deepest the box's bottom may go below the table top (m)."""


def box_corners(o: SceneObject) -> np.ndarray:
    """(8, 3) world corners of an object's box."""
    T = se3.pose_to_matrix(np.array(o.pose))
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    return se3.apply(T, signs * np.array(o.size) / 2)


def check_resting_boxes(
    objects: tuple[SceneObject, ...], fixed: tuple[SceneObject, ...] = (), rule: RestingRule = RestingRule()
) -> None:
    """Raise `SceneError` naming the first object that is tilted off its faces, sunk into the table or
    floating above the table, the other objects and the ``fixed`` boxes (a shelf's parts) under it."""
    boxes = [(o, box_corners(o)) for o in (*objects, *fixed)]
    for o, corners in boxes[: len(objects)]:
        R = se3.quat_to_matrix(np.array(o.pose[3:]))
        tilt = float(np.degrees(np.arccos(np.clip(np.abs(R[2]).max(), -1.0, 1.0))))
        if tilt > rule.max_tilt_deg:
            raise SceneError(
                f"object {o.id} ({o.cls}) is tilted {tilt:.0f} degrees off resting on a face "
                f"(at most {rule.max_tilt_deg:g})"
            )
        bottom, lo, hi = corners[:, 2].min(), corners[:, :2].min(0), corners[:, :2].max(0)
        if bottom < -rule.sink_tolerance:
            raise SceneError(f"object {o.id} ({o.cls}) is sunk {1000 * -bottom:.1f} mm into the table")
        support = 0.0
        for b, other in boxes:
            if b is o:
                continue
            top, blo, bhi = other[:, 2].max(), other[:, :2].min(0), other[:, :2].max(0)
            overlaps = np.all((lo < bhi - 1e-3) & (blo + 1e-3 < hi))
            if overlaps and top <= bottom + rule.sink_tolerance:
                support = max(support, top)
        if bottom - support > rule.float_tolerance:
            raise SceneError(
                f"object {o.id} ({o.cls}) floats {100 * (bottom - support):.1f} cm above what is under it"
            )
