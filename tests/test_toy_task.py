"""A fourth task is one package: a toy task defined only in this file plans and executes.

Everything the toy needs is here: a ManiSkill env (`SpotRearrangementEnv` subclass registered with
``register_env``) with two 5 cm cubes, its goal on clouds (a `GoalSpec`: red on blue) and its
`TaskDefinition` (``register_task``). The rest of the pipeline is the shipped one, driven only by the id:
``make_env`` -> ``observe`` -> ``build_planner`` (the geometric oracle, uniform object suggester, no MDE:
the toy has no trained models) -> closed-loop ``execute_plan``; success is the toy env's own ``evaluate()``.

The definition is registered for this module only (a fixture) and removed afterwards, so that tests
parametrized over ``task_ids()`` (``test_wrappers``) never see it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
import torch
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.actor import Actor

from spot_maniskill import se3
from spot_maniskill import task as task_registry
from spot_maniskill.cloud import CloudError, SegmentedCloud
from spot_maniskill.envs import make_env
from spot_maniskill.execution.closed_loop import execute_plan
from spot_maniskill.observation import observe
from spot_maniskill.pipeline import build_planner
from spot_maniskill.planners.goal import GoalSpec, GoalValues, box_centres, column_of
from spot_maniskill.scene import Scene, SceneError, SceneObject
from spot_maniskill.task import TaskDefinition, get_task, register_task
from spot_maniskill.tasks.base import SpotRearrangementEnv

TOY_ID = "SpotToyTwoBlocks-v1"
COLORS = {"red_block": (1.0, 0.34, 0.35, 1.0), "blue_block": (0.31, 0.47, 0.65, 1.0)}
SIZE = 0.05
Z_TOL, XY_TOL = 0.01, 0.015
ORACLE = dict(placement="oracle", object_suggester="uniform", deviation="none")


# --- the env ---------------------------------------------------------------------------------------------
@register_env(TOY_ID, max_episode_steps=1000)
class ToyTwoBlocksEnv(SpotRearrangementEnv):
    """Two 5 cm cubes apart on the table; success: red rests on blue, blue on the table, both static,
    neither held."""

    object_classes = tuple(COLORS)
    default_env_id = TOY_ID

    def _build_objects(self, geometry: tuple[SceneObject, ...]) -> list[Actor]:
        return [self._build_box(o, COLORS[o.cls], o.cls) for o in geometry]

    def sample_scene(self, rng: np.random.Generator, geometry=None) -> Scene:
        while True:
            xy = rng.uniform([-0.15, -0.15], [0.05, 0.15], size=(2, 2))
            if np.linalg.norm(xy[0] - xy[1]) > 0.12:
                break
        objects = tuple(
            SceneObject(
                i,
                cls,
                (SIZE, SIZE, SIZE),
                (*map(float, xy[i]), SIZE / 2, *map(float, se3.yaw_quat(rng.uniform(0, 2 * np.pi)))),
            )
            for i, cls in enumerate(COLORS)
        )
        return Scene(
            self.env_id,
            objects,
            {"type": "on", "top": "red_block", "bottom": "blue_block"},
            {"sampler": "toy"},
        )

    def _validate_task(self, scene: Scene) -> None:
        classes = sorted(o.cls for o in scene.objects)
        if classes != sorted(COLORS):
            raise SceneError(f"the toy task needs one each of {list(COLORS)}, got {classes}")
        for o in scene.objects:
            if not np.allclose(o.size, SIZE, atol=1e-4):
                raise SceneError(f"object {o.id} ({o.cls}): blocks are {SIZE} m cubes, got {o.size}")

    def _on_episode_scenes(self, env_idx: torch.Tensor, scenes: list[Scene]) -> None:
        if not hasattr(self, "_top_bottom") or len(self._top_bottom) != self.num_envs:
            self._top_bottom = torch.zeros((self.num_envs, 2), dtype=torch.long, device=self.device)
        for i, s in zip(env_idx.tolist(), scenes):
            ids = {o.cls: o.id for o in s.objects}
            goal = s.goal or {}
            top, bottom = goal.get("top", "red_block"), goal.get("bottom", "blue_block")
            self._top_bottom[i] = torch.tensor([ids[top], ids[bottom]], device=self.device)

    def load_on(self, object_id: int, env_index: int = 0) -> list[int]:
        pos = self.object_poses()[env_index, :, :3].cpu().numpy()
        near = np.linalg.norm(pos[:, :2] - pos[object_id, :2], axis=1) < SIZE
        above = pos[:, 2] > pos[object_id, 2] + SIZE / 2
        return [int(j) for j in np.flatnonzero(near & above) if j != object_id]

    def evaluate(self):
        pos = self.object_poses()[..., :3]  # (b, 2, 3)
        pair = torch.gather(pos, 1, self._top_bottom[:, :, None].expand(-1, -1, 3))
        top, bottom = pair[:, 0], pair[:, 1]
        bottom_on_table = torch.abs(bottom[:, 2] - SIZE / 2) < Z_TOL
        stacked = (torch.abs(top[:, 2] - bottom[:, 2] - SIZE) < Z_TOL) & (
            torch.linalg.norm(top[:, :2] - bottom[:, :2], axis=1) < XY_TOL
        )
        static = self.objects_static()
        grasped = self.any_grasped()
        success = bottom_on_table & stacked & static & ~grasped
        return {"success": success, "stacked": stacked, "is_static": static, "is_grasped": grasped}


# --- the goal on clouds ------------------------------------------------------------------------------------
@dataclass
class ToyOnGoal(GoalSpec):
    """h: blocks not in place, bottom-up (blue on the table, then red on blue); goal iff both are."""

    top: str = "red_block"
    bottom: str = "blue_block"
    table_z: float = 0.0

    def prepare(self, cloud: SegmentedCloud, ids: list[int]) -> np.ndarray:
        cols = []
        for name in (self.top, self.bottom):
            cand = cloud.ids_of_class(name)
            if not cand:
                raise CloudError(f"no {name} in the scene (classes: {cloud.classes}); the toy goal needs it")
            cols.append(column_of(cloud, ids, cand[0], "the toy goal needs it"))
        return np.array(cols)

    def evaluate(self, boxes: np.ndarray, context: np.ndarray) -> GoalValues:
        c = box_centres(boxes[:, context])  # (B, 2, 3): top, bottom
        top, bottom = c[:, 0], c[:, 1]
        bottom_ok = np.abs(bottom[:, 2] - (self.table_z + SIZE / 2)) < Z_TOL
        top_ok = (
            bottom_ok
            & (np.abs(top[:, 2] - bottom[:, 2] - SIZE) < Z_TOL)
            & (np.linalg.norm(top[:, :2] - bottom[:, :2], axis=1) < XY_TOL)
        )
        h = (~bottom_ok).astype(np.float64) + (~top_ok)
        score = -np.linalg.norm(top[:, :2] - bottom[:, :2], axis=1)
        return GoalValues(h, bottom_ok & top_ok, score)


def make_goal(scene_goal: Mapping[str, Any] | None = None, **params: Any) -> ToyOnGoal:
    for key in ("top", "bottom"):
        if scene_goal and key in scene_goal:
            params.setdefault(key, scene_goal[key])
    return ToyOnGoal(**params)


TOY_TASK = TaskDefinition(
    env_id=TOY_ID,
    env_class=ToyTwoBlocksEnv,
    make_goal=make_goal,
    scene_folder="toy_two_blocks",
    placements_per_object=4,
    uses_deviation=False,
)


@pytest.fixture(scope="module")
def toy_task():
    register_task(TOY_TASK)
    yield TOY_TASK
    # no public unregister: keep the registry as the other test modules expect it
    task_registry._TASKS.pop(TOY_ID, None)


def test_the_toy_definition_is_found_by_id_and_short_name(toy_task):
    assert get_task(TOY_ID) is toy_task and get_task("SpotToyTwoBlocks") is toy_task
    assert toy_task.short_name == "SpotToyTwoBlocks" and toy_task.priors == ()
    goal = toy_task.make_goal({"type": "on", "top": "blue_block", "bottom": "red_block"})
    assert (goal.top, goal.bottom) == ("blue_block", "red_block")


@pytest.mark.sim
def test_a_toy_task_defined_in_one_file_plans_and_executes(toy_task):
    env = make_env(TOY_ID, control_mode="pd_joint_pos")
    try:
        base = env.unwrapped
        assert isinstance(base, ToyTwoBlocksEnv) and base.env_id == TOY_ID
        obs, _ = env.reset(seed=0)  # the toy's own sampler
        scene = base.episode_scene()
        assert [o.cls for o in scene.objects] == ["red_block", "blue_block"]
        assert not bool(base.evaluate()["success"][0])
        # a scene file round trip: what the env wrote back is accepted again
        env.reset(seed=0, options={"scene": Scene.from_dict(base.current_scene().to_dict())})
        obs, _ = env.reset(seed=0, options={"scene": scene})

        cloud = observe(env, obs)
        assert sorted(cloud.movable_ids) == [0, 1]
        planner = build_planner(TOY_ID, scene.goal, **ORACLE)
        goal = planner.task
        assert isinstance(goal, ToyOnGoal) and goal.heuristic(cloud) == 1 and not goal.goal(cloud)
        rng = np.random.default_rng(0)
        plan = planner.plan(cloud, rng)
        assert plan.found, plan.stats.reason
        assert [s.object_class for s in plan.steps] == ["red_block"], plan.describe()

        result = execute_plan(
            env, plan, planner_fn=lambda c: planner.plan(c, rng), closed_loop=True, cloud=cloud
        )
        assert result.success, result.to_dict()
        assert bool(base.evaluate()["success"][0]) and base.load_on(1) == [0]  # red on blue
        assert goal.goal(result.steps[-1].cloud)  # the goal on clouds agrees with the env
    finally:
        env.close()


def test_a_task_without_a_next_move_refuses_dense_rewards_by_name(toy_task):
    with pytest.raises(ValueError, match=r"supports reward_mode 'sparse', 'none' \(got 'dense'\)"):
        make_env(TOY_ID, reward_mode="dense")
