"""A dish whose lower part its host hid: the executor looks at it again once lifted and raises the place
(`ExecutorConfig.reobserve_held`): the rule on synthetic clouds, and a sim run judged by the simulator's
poses."""

from types import SimpleNamespace

import numpy as np
import pytest

from spot_maniskill import se3
from spot_maniskill.cloud import TABLE_ID, SegmentedCloud
from spot_maniskill.envs import make_env
from spot_maniskill.execution import StepExecutor, cheap_steps, render_cloud
from spot_maniskill.execution.drive import drive
from spot_maniskill.execution.executor import ExecutorConfig
from spot_maniskill.execution.grasps import Grasp
from spot_maniskill.learning.refinement import snap_to_support
from spot_maniskill.planners.synthetic import table_points
from spot_maniskill.scene import Scene
from spot_maniskill.shapes import object_corners
from spot_maniskill.tasks.table_bussing.tableware import CUP, PLATE, TABLEWARE, rest_offset, surface_points


def test_the_part_of_a_held_dish_seen_only_once_lifted_raises_the_place():
    """A cup standing in a cup, seen above the lower one's rim only (3.7 cm of it hidden), targeted onto a
    plate: lifted 10 cm with the hand, its whole body is seen and the place goes up by about the hidden
    length; turned 15 deg in the fingers, it goes up further, as the cup hangs lower."""
    lower = surface_points(CUP, np.zeros(3), seed=3)
    lower = lower[np.linalg.norm(lower[:, :2], axis=1) > CUP.inner_lip_radius - 0.001]  # walls and rim
    foot = np.array([0.0, 0.0, rest_offset(CUP, CUP)])
    whole = surface_points(CUP, foot, seed=4)
    seen = whole[whole[:, 2] > CUP.height + 0.002]
    plate = surface_points(PLATE, np.array([0.3, 0.0, 0.0]), seed=5)
    table = table_points(0.0, half=0.4, spacing=0.01)
    cloud = SegmentedCloud(
        np.concatenate([seen, lower, plate, table]),
        np.repeat([6, 5, 1, TABLE_ID], [len(seen), len(lower), len(plate), len(table)]),
        {6: "cup", 5: "cup", 1: "plate", TABLE_ID: "table"},
    )
    # the plan rests the seen part on the plate's floor
    T = se3.make_transform(np.eye(3), [0.3, 0.0, PLATE.floor_thickness + 0.002 - seen[:, 2].min()])
    grasp_tcp = se3.make_transform(np.eye(3), [CUP.rim_grasp_radius, 0.0, foot[2] + CUP.height - 0.01])
    grasp = Grasp(grasp_tcp, "rim", 0.004, foot, np.ones(3), float(seen[:, 2].max()), float(seen[:, 2].min()))
    lifted = se3.make_transform(np.eye(3), [0.0, 0.0, 0.1]) @ grasp_tcp

    def executor(held: np.ndarray):
        observed = SegmentedCloud(held, np.full(len(held), 6), {6: "cup"})
        return SimpleNamespace(observe=lambda: observed, tcp=lambda: lifted, config=ExecutorConfig())

    rise_whole, hidden = StepExecutor.hidden_part(executor(whole + [0, 0, 0.1]), cloud, 6, grasp, T)
    assert len(hidden) > 100 and hidden[:, 2].min() < foot[2] + 0.003
    assert 0.03 < rise_whole < 0.045  # the plate's floor now meets the foot, 3.7 cm under the seen part

    # seen whole before (nothing hidden), nothing is raised; turned 15 deg in the fingers, it hangs lower
    rise, hidden = StepExecutor.hidden_part(executor(seen + [0, 0, 0.1]), cloud, 6, grasp, T)
    assert rise == 0.0 and len(hidden) == 0
    turn = se3.make_transform(se3.rot_y(np.radians(-15.0)))  # about the rim's tangent: the far side drops
    swung = se3.apply(lifted @ turn @ se3.invert(lifted), whole + [0, 0, 0.1])  # turned about the TCP
    assert StepExecutor.hidden_part(executor(swung), cloud, 6, grasp, T)[0] > rise_whole + 0.005


# (id, class, centre): a two-plate stack (the host), cup 6 standing in cup 5, two nested bowls, a plate
OBJECTS = [
    (0, "plate", (0.0, -0.05, 0.015)),
    (1, "plate", (0.0, -0.05, 0.039)),
    (2, "plate", (0.2, -0.3, 0.015)),
    (3, "bowl", (0.05, 0.28, 0.0325)),
    (4, "bowl", (0.05, 0.28, 0.06646)),
    (5, "cup", (-0.22, 0.2, 0.0425)),
    (6, "cup", (-0.22, 0.2, 0.0905)),
]


@pytest.mark.sim
def test_a_cup_taken_off_a_cup_is_placed_at_its_whole_height():
    """Seen in the lower cup, the upper cup's bottom 3.7 cm are hidden, so the snapped target rests the part
    that was seen and lies 3 cm too low: pressed into the plate, the cup turned 20-50 deg in the fingers and
    landed 1.5-2.5 cm off the plate's axis. Lifted, its bottom is seen and the place raised by about that."""
    scene = {
        "format": "spot-maniskill-scene/1",
        "env_id": "SpotTableBussing-v1",
        "objects": [
            {"id": i, "class": c, "size": list(TABLEWARE[c].size), "pose": [*p, 1.0, 0.0, 0.0, 0.0]}
            for i, c, p in OBJECTS
        ],
        "goal": {"type": "stack_on_reference", "reference": 0},
        "meta": {"variant": "seven_dishes"},
    }
    env = make_env("SpotTableBussing", control_mode="pd_joint_pos", variant="seven_dishes")
    try:
        env.reset(seed=0, options={"scene": Scene.from_dict(scene, source="test")})
        ex = StepExecutor(env)
        assert ex.config.reobserve_held  # table bussing's executor
        with cheap_steps(env):
            for _ in range(30):
                env.step(ex.hold_action())
        poses = env.unwrapped.object_poses()[0].numpy()
        plate, cup = se3.pose_to_matrix(poses[1]), se3.pose_to_matrix(poses[6])
        rest_z = plate[2, 3] - PLATE.height / 2 + rest_offset(CUP, PLATE) + CUP.height / 2
        cloud = render_cloud(env)
        corners = dict(zip(cloud.movable_ids, object_corners(cloud, cloud.movable_ids)))
        lift = se3.make_transform(np.eye(3), [*(plate[:2, 3] - cup[:2, 3]), rest_z + 0.06 - cup[2, 3]])
        T = snap_to_support(lift, cloud, 6, corners, 0)
        assert (T @ cup)[2, 3] - rest_z < -0.02  # the target rests only the part that was seen
        with cheap_steps(env):
            result, _, _ = drive(env, ex.step_actions(cloud, 6, T))
            for _ in range(20):
                env.step(ex.hold_action())
        assert result.ok, result.to_dict()
        assert 0.02 < result.hidden_rise < 0.05
        # verified against the whole dish: the prediction of its seen part alone was 2.2-2.5 cm off the
        # re-observed cup's box centre while the cup sat 4-6 mm from the plate's axis
        assert result.placement_error < 0.012
        final = se3.pose_to_matrix(env.unwrapped.object_poses()[0, 6].numpy())
        assert np.linalg.norm(final[:2, 3] - plate[:2, 3]) < 0.01
        assert np.degrees(np.arccos(np.clip(final[2, 2], -1, 1))) < 3.0
    finally:
        env.close()
