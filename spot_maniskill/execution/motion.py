"""ManiSkill's Panda motion planner (mplib, through ``PandaArmMotionPlanningSolver``) as the executor uses it.

Plans start from given joints (9,) so that a whole pick-and-place can be planned dry, segment after
segment: TCP pose targets (screw motion or RRT-Connect, with an IK reachability check first, since mplib's
screw loop does not terminate for some unreachable targets) and joint targets. mplib's screw motion
integrates the twist to the target open loop, so a long move with a large wrist rotation ends off it (1.5 cm
measured from the observation pose to a body grasp's pre-grasp); such a path is continued by further screw
motions from where it ended until it is within ``goal_tolerance`` (0.5 mm: a rim pinch's descent that
ends 2 mm short holds a plate's lip by 2 mm less of its height). Obstacles are observed world
points (voxel subsampled) and the held object an attached box on the TCP. A plan is mplib's result dict
(``"position"``: joint waypoints at the env's control timestep) or None; mplib's exceptions and console
output are swallowed, and the seconds spent planning add up in ``planning_time``.
"""

from __future__ import annotations

import contextlib
import io
import time

import numpy as np

from spot_maniskill import se3
from spot_maniskill.observation import voxel_subsample


class MotionPlanner:
    """mplib planner for the Panda of one ManiSkill env (``control_mode="pd_joint_pos"``, one sub-scene).

    ``joint_vel_limits`` / ``joint_acc_limits``: fractions of the Panda's limits for the time
    parameterisation; ``rrt_planning_time``: seconds per RRT-Connect plan; ``ik_restarts``: random restarts
    of the IK reachability check; ``obstacle_voxel`` / ``obstacle_radius``: voxel size of the obstacle
    points and their collision radius (m)."""

    def __init__(
        self,
        env,
        *,
        joint_vel_limits: float,
        joint_acc_limits: float,
        rrt_planning_time: float,
        ik_restarts: int,
        obstacle_voxel: float,
        obstacle_radius: float,
        goal_tolerance: float = 0.0005,
        max_refinements: int = 3,
    ):
        from mani_skill.examples.motionplanning.panda.motionplanner import PandaArmMotionPlanningSolver

        self.base = env.unwrapped
        self.rrt_planning_time = rrt_planning_time
        self.ik_restarts = ik_restarts
        self.obstacle_voxel = obstacle_voxel
        self.obstacle_radius = obstacle_radius
        self.goal_tolerance = goal_tolerance
        self.max_refinements = max_refinements
        self.solver = PandaArmMotionPlanningSolver(
            env,
            debug=False,
            vis=False,
            base_pose=self.base.agent.robot.pose,
            visualize_target_grasp_pose=False,
            print_env_info=False,
            joint_vel_limits=joint_vel_limits,
            joint_acc_limits=joint_acc_limits,
        )
        self.mp = self.solver.planner
        self.attached = False
        """Whether a held-object box is attached (pose plans use it only then)."""
        self.planning_time = 0.0

    def set_obstacles(self, points: np.ndarray | None) -> bool:
        """Give mplib these world points as obstacles; returns whether there are any."""
        if points is None or len(points) == 0:
            return False
        pts = np.asarray(points, dtype=np.float64)
        pts = pts[voxel_subsample(pts, self.obstacle_voxel)]
        self.mp.update_point_cloud(pts, radius=self.obstacle_radius)
        return True

    def attach_box(self, size: np.ndarray, pose_in_tcp: np.ndarray) -> None:
        """Attach a box of ``size`` (3,) at ``pose_in_tcp`` (4x4, in the TCP frame) as the held object."""
        self.mp.update_attached_box(np.asarray(size).tolist(), se3.matrix_to_pose(pose_in_tcp).tolist())
        self.attached = True

    def detach(self) -> None:
        self.mp.planning_world.remove_attach()
        self.attached = False

    def _quiet(self):
        return contextlib.redirect_stdout(io.StringIO())

    def plan_pose(self, target: np.ndarray, qpos: np.ndarray, method: str, obstacles: bool, attach: bool):
        """Plan from ``qpos`` (9,) to the TCP pose ``target`` (world 4x4) with ``method`` ("screw", else
        RRT-Connect); the result dict or None."""
        t0 = time.perf_counter()
        dt = self.base.control_timestep
        goal = se3.matrix_to_pose(target)
        attach = attach and self.attached
        try:
            with self._quiet():
                if not self._reachable(goal, qpos, obstacles, attach):
                    res = None
                elif method == "screw":
                    res = self._screw(goal, target, qpos, obstacles, attach)
                else:
                    res = self.mp.plan_qpos_to_pose(
                        goal,
                        qpos,
                        time_step=dt,
                        use_point_cloud=obstacles,
                        use_attach=attach,
                        planning_time=self.rrt_planning_time,
                        wrt_world=True,
                    )
        except Exception:  # mplib raises on some degenerate inputs; a failed plan either way
            res = None
        self.planning_time += time.perf_counter() - t0
        if res is None or res.get("status") != "Success" or len(res["position"]) == 0:
            return None
        return res

    def _screw(self, goal7: np.ndarray, target: np.ndarray, qpos: np.ndarray, obstacles: bool, attach: bool):
        """mplib's screw motion to ``target``, continued from its end while that is more than
        ``goal_tolerance`` from the target (``max_refinements`` times; the path so far if one fails)."""
        dt = self.base.control_timestep
        qpos = np.asarray(qpos, dtype=np.float64)
        res = self.mp.plan_screw(goal7, qpos, time_step=dt, use_point_cloud=obstacles, use_attach=attach)
        for _ in range(self.max_refinements):
            if res.get("status") != "Success" or len(res["position"]) == 0:
                return res
            end = np.concatenate([np.asarray(res["position"][-1], dtype=np.float64), qpos[7:]])
            if np.linalg.norm(self.tcp_pose(end)[:3, 3] - target[:3, 3]) <= self.goal_tolerance:
                return res
            more = self.mp.plan_screw(goal7, end, time_step=dt, use_point_cloud=obstacles, use_attach=attach)
            if more.get("status") != "Success" or len(more["position"]) == 0:
                return res
            res = {**res, "position": np.concatenate([res["position"], more["position"]])}
        return res

    def reachable(self, target: np.ndarray, qpos: np.ndarray, obstacles: bool) -> bool:
        """Whether the TCP pose ``target`` (world 4x4) has a joint solution clear of the obstacle points
        (IK with ``ik_restarts`` random restarts, seeded at ``qpos``); no path is planned."""
        t0 = time.perf_counter()
        with self._quiet():
            ok = self._reachable(se3.matrix_to_pose(target), qpos, obstacles, False)
        self.planning_time += time.perf_counter() - t0
        return ok

    def _reachable(self, goal7: np.ndarray, qpos: np.ndarray, obstacles: bool, attach: bool) -> bool:
        world = self.mp.planning_world
        world.set_use_point_cloud(obstacles)
        world.set_use_attach(attach)
        status, _ = self.mp.IK(self.mp.transform_goal_to_wrt_base(goal7), qpos, n_init_qpos=self.ik_restarts)
        return status == "Success"

    def plan_qpos(self, goal: np.ndarray, qpos: np.ndarray, obstacles: bool):
        """Plan (RRT-Connect) from ``qpos`` (9,) to the arm joints ``goal`` (7,); the result dict or None."""
        t0 = time.perf_counter()
        try:
            with self._quiet():
                res = self.mp.plan_qpos_to_qpos(
                    [np.asarray(goal, dtype=np.float64)],
                    qpos,
                    time_step=self.base.control_timestep,
                    use_point_cloud=obstacles,
                    planning_time=self.rrt_planning_time,
                )
        except Exception:
            res = None
        self.planning_time += time.perf_counter() - t0
        if res is None or res.get("status") != "Success" or len(res["position"]) == 0:
            return None
        return res

    def tcp_pose(self, qpos: np.ndarray) -> np.ndarray:
        """World 4x4 TCP pose at the joints ``qpos`` (9,) (forward kinematics)."""
        q = np.asarray(qpos, dtype=np.float64)
        self.mp.pinocchio_model.compute_forward_kinematics(q)
        link = self.mp.link_name_2_idx[self.mp.move_group]
        pose = np.asarray(self.mp.pinocchio_model.get_link_pose(link))
        base = se3.pose_to_matrix(self.base.agent.robot.pose.raw_pose[0].cpu().numpy())
        return base @ se3.pose_to_matrix(pose)
