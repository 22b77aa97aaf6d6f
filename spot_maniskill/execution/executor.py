"""Execute one SPOT plan step <object, T> on the Panda with ManiSkill's motion planner (`motion`).

Everything the executor decides comes from the segmented point cloud and the robot's own state (joint
positions, TCP forward kinematics, finger opening); simulator object poses are never read.

One step, with T the world-frame 4x4 applied to the object's points:

1. grasps from the object's points (`grasps.grasp_candidates`), nearest the wrist's yaw first;
2. for each candidate, the whole motion is planned dry (mplib, chained from the current joints) and the
   first candidate whose every segment plans is kept: pre-grasp above -> descend -> (close) -> lift straight
   up -> transit (screw, else RRT-Connect) to above the place pose, high enough to clear the objects near
   the pick -> place corridor -> descend to the place pose (+ a few mm) -> (open) -> retreat up -> back to
   the observation pose (`OBSERVE_QPOS`); every pose target is checked with IK first;
3. the place pose is ``T @ grasp`` (the object is assumed rigidly held at its pre-grasp estimate, so the
   object ends at T applied to its pose, rotation included);
4. other objects are obstacles for mplib from their observed points (voxel subsampled); the held object
   is an attached box during the transit;
5. checks: no grasp, a segment that does not plan, fingers closed on nothing after the grasp / the lift /
   the transit (finger opening from the joint encoders), and, after re-observing, the object's points far
   from T applied to its old points.

The motion is a generator of ``pd_joint_pos`` actions (7 arm joints + gripper command), planned lazily
from the robot's current joints: `spot_maniskill.execution.drive.execute_step` drives it with ``env.step``
(blocking) and `spot_maniskill.execution.policy.SpotPolicy` hands the same actions out one per ``act``
call. Failures are returned as a `StepResult` with ``ok=False`` and a reason, never raised.
"""

from __future__ import annotations

import time
from collections.abc import Generator
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from spot_maniskill import se3
from spot_maniskill.cloud import TABLE_ID, SegmentedCloud
from spot_maniskill.execution.grasps import (
    DISH_CLASSES,
    GRIPPER_MAX_OPENING,
    Grasp,
    GraspConfig,
    GraspError,
    fingers_blocked,
    grasp_candidates,
    order_after_failures,
    upright_frame,
)
from spot_maniskill.execution.motion import MotionPlanner
from spot_maniskill.execution.observe import render_cloud
from spot_maniskill.execution.righting import (
    LyingEstimate,
    RightingConfig,
    UpsideDownEstimate,
    body_grasps,
    estimate_lying,
    estimate_upside_down,
    flip_grasps,
    flip_transform,
    upright_transforms,
)
from spot_maniskill.geometry import chamfer_distance
from spot_maniskill.observation import CloudConfig
from spot_maniskill.robot import OBSERVE_QPOS, PANDA_BASE
from spot_maniskill.serialization import jsonable
from spot_maniskill.shapes import oriented_box, revolved_rest_shift
from spot_maniskill.symmetry import symmetry_order

Actions = Generator[np.ndarray, None, Any]

OPEN, CLOSED = 1.0, -1.0
"""Normalised gripper commands of ``pd_joint_pos`` (finger targets 0.04 m and -0.01 m)."""
HIDDEN_MARGIN = 0.003
"""Held-dish points this far (m) below its lowest point seen before the grasp were hidden then."""


def width_command(width: float) -> float:
    """The normalised gripper command whose finger targets give this opening (m, both fingers)."""
    return float(np.clip(2 * (width / 2 + 0.01) / 0.05 - 1, -1.0, 1.0))


@dataclass(frozen=True)
class ExecutorConfig:
    pregrasp_height: float = 0.06
    """Pre-grasp (and post-place retreat) TCP offset straight up from the grasp (m)."""
    min_lift: float = 0.08
    """The held object is first lifted this far straight up."""
    lift_slowdown: int = 1
    """The lift is followed this many times slower than planned (its waypoints interpolated): a dish lifted
    at full speed off a nested one drags it along (a cup lifted out of a cup tips the lower cup over in
    its bowl)."""
    transit_slowdown: int = 1
    """The same for the transit with the object held (a cup held by its lip slips out when swung fast)."""
    turn_clearance: float = 0.01
    """A dish set upright (`right_lying`) is lifted until it would clear the table by this however it turned
    about the TCP: the transit turns it upright."""
    max_dip: float | None = 0.01
    """A planned path whose TCP goes more than this (m) below both its start and its target is refused and
    the segment's next method tried: RRT-Connect paths wander in joint space, and the motion planner does
    not see the table (a lying cup's transit to upright was planned 3.8 cm below it and dragged the cup
    along the table). None: no check."""
    transit_clearance: float = 0.04
    """At the end of the transit the held object's bottom clears the highest other object near the
    pick -> place corridor by this (mplib checks the path against all obstacle points)."""
    corridor_margin: float = 0.05
    """Obstacle points within the held object's radius plus this of the pick -> place line count."""
    release_height: float = 0.006
    """The object is released this far above its target pose."""
    joint_vel_limits: float = 0.9
    joint_acc_limits: float = 0.9
    """Fractions of the Panda's joint velocity and acceleration limits for mplib's time parameterisation."""
    gripper_steps: int = 10
    rim_opening: float | None = None
    """Rim pinches: the fingers pre-shape to this many times the dish's estimated rim radius (capped at the
    full opening) at the pre-grasp pose and close from there, the command ramping to closed over
    ``soft_close_steps``. Fully open (8 cm) and closed in one control step, the inner finger of a cup pinch
    hits the lip with ~0.04 N s (enough to make the 47 g cup jump 5 mm and its foot shove the plate under
    it 6 cm sideways). Relative to the radius because the rim estimate of a large, partly seen plate is
    less exact: a fixed 3 cm lets plate pinches miss the lip. None: fully open, one-step close."""
    soft_close_steps: int = 8
    soft_release_steps: int | None = None
    """The release ramps the finger command from the grasp's closed opening to the release opening over
    this many control steps. Opened in one step, a rim pinch's fingers leave the squeezed 4 mm lip at
    once and the cup pops out sideways: from the state saved just before one release of a cup onto the
    plate topping a five-dish tower, 3 of 4 one-step releases left it lying or leaning, 0 of 7 releases
    ramped over 12-16 steps (4 steps: 1 of 1). None: one step."""
    finger_clearance: float | None = None
    """Grasps whose fingers, at their pre-grasp opening, would descend within this (m) of another
    object's points (`grasps.fingers_blocked`) are tried after those that clear them, order otherwise
    kept. None: off (candidates in the grasp family's order)."""
    settle_steps: int = 3
    """Extra steps holding a segment's last waypoint so the PD controller catches up."""
    min_grasp_width: float = 0.004
    """Finger opening (m) below which the gripper holds nothing (halved for thin grasps such as a rim)."""
    release_opening: float | None = None
    """Finger opening (m, both fingers) to release to; None opens fully (unless ``release_margin``)."""
    release_margin: float | None = None
    """Release to the grasp's expected width plus this (m), so the fingers do not sweep into the
    neighbours of a tightly packed block; None: ``release_opening``."""
    obstacle_voxel: float = 0.01
    obstacle_radius: float = 0.004
    """Voxel size for the obstacle points handed to mplib and their collision radius (m)."""
    finger_reach: float = 0.02
    """How far (m) the fingers reach below the TCP (for the held-object box of a rim pinch)."""
    grasp_retries: int = 1
    """Times a step whose grasp closed on nothing ("not_grasped") is retried from a fresh observation."""
    failed_grasp_radius: float = 0.015
    """Grasps of an object within this (m, TCP position) of one that closed on nothing or dropped it earlier
    in the episode are tried last (`order_after_failures`); the memory is cleared per plan execution."""
    unchecked_descents: bool = False
    """Plan the approach, place and retreat (the straight vertical moves at the grasp and the place) without
    the obstacle points: voxelised and inflated, they close the 2 cm finger gaps between packed blocks.
    On for constrained packing (its task definition's ``executor`` fields)."""
    attach_held: bool = True
    """Model the held object as an attached box during the transit."""
    dry_run_passes: int = 3
    """Passes over the grasp candidates before a step is "unreachable": the motion planner's IK restarts
    and RRT are random, so a candidate that failed to plan can plan on the next pass (a grasp beside a
    tall tower, where few arm configurations are collision-free). Later passes run only when every
    candidate failed the one before."""
    rrt_planning_time: float = 1.0
    ik_restarts: int = 10
    """Random restarts of the IK reachability check run before every pose plan."""
    verify: bool = True
    """Re-observe after the step and compare with T applied to the object's old points."""
    target_tolerance: float = 0.03
    """Bbox-centre distance (m) of the re-observed object from its prediction beyond which the step failed."""
    return_to_observe: bool = True
    reuse_tolerance: float = 0.03
    """A dry-run segment is followed as planned when the joints are within this (rad) of its start;
    otherwise it is re-planned from the actual joints."""
    measured_start: tuple[str, ...] = ()
    """Segments always re-planned from the measured joints (the dry run's path is the fallback): the arm
    ends a grasp or a place held up a few mm by the object when the prediction was low, and a path from
    the planned end first drives the fingers down by that much (into a dish just released). "lift" and
    "retreat" in table bussing."""
    reobserve_held: bool = False
    """After the lift, look at the held dish again: what its host hid when it was seen (the lower part of a
    cup standing in a cup or a bowl) hangs below the fingers now. Where those points would meet the
    support at the target (the rest of `shapes.revolved_rest_shift` about the placed dish's axis, with
    and without them), the transit, the place and the retreat are raised by the difference: the plan's
    target rests only the part that was seen, so a cup taken off a cup went 3 cm too low and turned
    20-50 deg in the fingers. A dish that turned in the fingers and hangs lower is raised for the same way.
    The step is then verified against the whole dish. Revolved classes only (symmetry order 0). On for
    table bussing."""
    right_lying: bool = False
    """A dish lying on its side (`righting.estimate_lying`) or standing on its rim
    (`righting.estimate_upside_down`), which no rim pinch can take, is grasped across its body and set
    upright where it lay instead of executing the step (reason "righted", "not_righted" when it has not
    come upright, "off_target" when the cameras no longer see it); the closed loop then plans again. On
    for table bussing: a dropped cup otherwise stays on its side for the rest of the episode."""
    righting: RightingConfig = field(default_factory=RightingConfig)
    grasp: GraspConfig = field(default_factory=GraspConfig)
    cloud: CloudConfig = field(default_factory=CloudConfig)


def executor_config_for(env) -> ExecutorConfig:
    """`ExecutorConfig` with the fields the env's task definition sets (`TaskDefinition.executor`)."""
    from spot_maniskill.task import get_task

    return ExecutorConfig(**get_task(env.unwrapped.env_id).executor)


@dataclass
class StepResult:
    """Outcome of one plan step (JSON-serialisable through `to_dict`)."""

    ok: bool
    reason: str
    """"ok", or the failure: "no_points", "no_grasp", "unreachable" (no candidate's motion plans),
    "plan_failed:<segment>", "not_grasped", "dropped", "off_target"; "righted" / "not_righted" when the
    object lay on its side and was set upright instead (`ExecutorConfig.right_lying`)."""
    step_index: int
    object_id: int
    object_class: str
    phase: str = ""
    """Last phase reached ("plan", a segment name, "verify", "done")."""
    env_steps: int = 0
    timings: dict[str, float] = field(default_factory=dict)
    """Seconds: planning (mplib), observe (rendering), motion (env.step, when driven by `execute_step`), total."""
    grasp: dict[str, Any] | None = None
    candidates_tried: int = 0
    gripper_width: float | None = None
    placement_error: float | None = None
    """Distance (m) of the re-observed object's bbox centre from its predicted one."""
    hidden_rise: float | None = None
    """How far (m) the place was raised for the part of the held dish seen only after the lift (None: no
    such part)."""
    chamfer: float | None = None
    """Chamfer distance (m) between the re-observed and predicted object points: the average of the two
    directed mean nearest-neighbour distances."""
    deviation: dict[int, float] = field(default_factory=dict)
    """Per-object deviation from the plan's prediction (filled in by the closed loop)."""
    retries: int = 0
    """Grasp attempts repeated after the fingers closed on nothing (`ExecutorConfig.grasp_retries`)."""
    occluded: list[int] = field(default_factory=list)
    """Objects out of view after the step, carried over from the prediction (`remember_occluded`)."""
    cloud: SegmentedCloud | None = field(default=None, repr=False)
    """Cloud observed after the step (not serialised)."""

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "cloud"}  # no copy of the cloud
        d["deviation"] = {str(k): float(v) for k, v in self.deviation.items()}
        return jsonable(d)


# --- geometry helpers ------------------------------------------------------------------------------------
def bbox_centre(points: np.ndarray) -> np.ndarray:
    return 0.5 * (points.min(axis=0) + points.max(axis=0))


def _segment_distance(xy: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of 2-D points from the segment a-b."""
    d = b - a
    t = np.clip(((xy - a) @ d) / max(float(d @ d), 1e-12), 0.0, 1.0)
    return np.linalg.norm(xy - (a + t[:, None] * d), axis=1)


def _raise(T: np.ndarray, dz: float) -> np.ndarray:
    out = np.array(T, dtype=np.float64, copy=True)
    out[2, 3] += dz
    return out


def slowed(result: dict, factor: int) -> dict:
    """A planned path followed ``factor`` times slower: joint waypoints linearly interpolated."""
    path = np.asarray(result["position"], dtype=np.float64)
    if factor <= 1 or len(path) < 2:
        return result
    t = np.linspace(0.0, len(path) - 1, (len(path) - 1) * factor + 1)
    dense = np.stack([np.interp(t, np.arange(len(path)), path[:, j]) for j in range(path.shape[1])], 1)
    return {**result, "position": dense}


@dataclass
class _Segment:
    name: str
    target: np.ndarray
    """4x4 TCP target, or (7,) joint target for kind "qpos"."""
    kind: str = "pose"
    methods: tuple[str, ...] = ("screw",)
    attach: bool = False
    gripper_after: float | None = None
    ramp_from: float | None = None
    """Ramp the gripper command after the segment from this opening (m) instead of setting it at once
    (`ExecutorConfig.rim_opening`, `ExecutorConfig.soft_release_steps`)."""
    ramp_steps: int | None = None
    """Control steps of that ramp; None: ``ExecutorConfig.soft_close_steps``."""
    check_obstacles: bool = True
    slowdown: int = 1
    """Follow the planned path this many times slower (`ExecutorConfig.lift_slowdown`)."""
    result: dict | None = None
    start: np.ndarray | None = None


def raise_segments(segments: list[_Segment], names: tuple[str, ...], dz: float) -> None:
    """Raise the TCP targets of the named pose segments by ``dz`` and drop their dry-run paths (they are
    planned again from the measured joints)."""
    for seg in segments:
        if seg.name in names and seg.kind == "pose":
            seg.target = seg.target.copy()
            seg.target[2, 3] += dz
            seg.result, seg.start = None, None


class StepExecutor:
    """Pick-and-place executor for one ManiSkill SPOT env (``control_mode="pd_joint_pos"``, one sub-scene)."""

    def __init__(self, env, config: ExecutorConfig | None = None):
        base = env.unwrapped
        if base.control_mode not in ("pd_joint_pos",):
            raise ValueError(f"the executor needs control_mode='pd_joint_pos', got {base.control_mode!r}")
        if base.num_envs != 1:
            raise ValueError(f"the executor drives one sub-scene, got num_envs={base.num_envs}")
        self.env = env
        self.base = base
        self.config = config = config or executor_config_for(env)
        self.motion = MotionPlanner(
            env,
            joint_vel_limits=config.joint_vel_limits,
            joint_acc_limits=config.joint_acc_limits,
            rrt_planning_time=config.rrt_planning_time,
            ik_restarts=config.ik_restarts,
            obstacle_voxel=config.obstacle_voxel,
            obstacle_radius=config.obstacle_radius,
        )
        self.gripper = OPEN
        self.observe_time = 0.0
        self.failed_grasps: dict[int, list[np.ndarray]] = {}
        """TCP positions of this episode's grasps that closed on nothing or dropped the object, per object."""

    # --- robot state (proprioception) ------------------------------------------------------------------
    def qpos(self) -> np.ndarray:
        return self.base.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)

    def tcp(self) -> np.ndarray:
        return se3.pose_to_matrix(self.base.agent.tcp.pose.raw_pose[0].cpu().numpy())

    def gripper_width(self) -> float:
        q = self.qpos()
        return float(q[7] + q[8])

    def hold_action(self) -> np.ndarray:
        return np.hstack([self.qpos()[:7], self.gripper])

    def observe(self) -> SegmentedCloud:
        t0 = time.perf_counter()
        cloud = render_cloud(self.env, self.config.cloud)
        self.observe_time += time.perf_counter() - t0
        return cloud

    # --- motion planning --------------------------------------------------------------------------------
    def attach_held(self, grasp: Grasp) -> bool:
        """Model the held object as a box on the TCP for mplib (shrunk 2 mm a side so it clears the
        fingers); for a rim pinch only the part below the fingertips. Returns whether a box is attached."""
        cfg = self.config
        lo, centre = grasp.bottom, np.array(grasp.object_centre, dtype=np.float64)
        size = np.maximum(np.asarray(grasp.object_extents, dtype=np.float64) - 0.004, 0.0)
        if grasp.kind == "rim":
            hi = grasp.tcp[2, 3] - cfg.finger_reach
            size[2] = hi - lo
            centre[2] = 0.5 * (lo + hi)
        if np.min(size) < 0.005:
            self.motion.detach()
            return False
        self.motion.attach_box(size, se3.invert(grasp.tcp) @ upright_frame(grasp.tcp, centre))
        return True

    def _plan_segment(self, seg: _Segment, qpos: np.ndarray, obstacles: bool) -> dict | None:
        if seg.kind == "qpos":
            res = self.motion.plan_qpos(seg.target, qpos, obstacles)
            if res is None:  # fall back to a screw motion to the observation TCP pose
                res = self.motion.plan_pose(
                    self.motion.tcp_pose(OBSERVE_QPOS), qpos, "screw", obstacles, False
                )
            return res
        for method in seg.methods:
            res = self.motion.plan_pose(seg.target, qpos, method, obstacles, seg.attach)
            if res is not None and not self.dips(res, qpos, seg.target):
                return slowed(res, seg.slowdown)
        return None

    def dips(self, result: dict, qpos: np.ndarray, target: np.ndarray) -> bool:
        """Whether the planned path's TCP goes more than `ExecutorConfig.max_dip` below both its start
        (``qpos``) and ``target`` (forward kinematics of every waypoint)."""
        if self.config.max_dip is None:
            return False
        q = np.array(qpos, dtype=np.float64, copy=True)
        floor = min(self.motion.tcp_pose(q)[2, 3], target[2, 3]) - self.config.max_dip
        for waypoint in result["position"]:
            q[:7] = waypoint
            if self.motion.tcp_pose(q)[2, 3] < floor:
                return True
        return False

    # --- actions --------------------------------------------------------------------------------------------
    def follow(self, result: dict) -> Actions:
        path = result["position"]
        for q in path:
            yield np.hstack([q, self.gripper])
        for _ in range(self.config.settle_steps):
            yield np.hstack([path[-1], self.gripper])

    def set_gripper(
        self,
        command: float,
        steps: int | None = None,
        ramp_from: float | None = None,
        ramp_steps: int | None = None,
    ) -> Actions:
        """Command the gripper with the arm held; ``ramp_from`` (m): ramp the command from that opening to
        ``command`` over ``ramp_steps`` (default ``soft_close_steps``) first."""
        hold = self.qpos()[:7]
        if ramp_from is not None:
            start = width_command(ramp_from)
            n = self.config.soft_close_steps if ramp_steps is None else ramp_steps
            for i in range(1, n + 1):
                self.gripper = start + (float(command) - start) * i / n
                yield np.hstack([hold, self.gripper])
        self.gripper = float(command)
        for _ in range(self.config.gripper_steps if steps is None else steps):
            yield np.hstack([hold, self.gripper])

    def close_command(self, g: Grasp) -> float:
        """The gripper command that closes on ``g``: fully closed, but for a body grasp only
        ``RightingConfig.squeeze`` below the body's width: closing the fingers fully on a dish's body drives
        them through its thin wall (its collision pieces are 4 mm shells)."""
        if g.kind == "body":
            return width_command(self.closed_opening(g))
        return CLOSED

    def closed_opening(self, g: Grasp) -> float:
        """Finger opening (m) where `close_command` of ``g`` holds the fingers: a body grasp's squeezed
        width, else 0 (the pinch's command drives past closed, the lip stops the fingers)."""
        if g.kind == "body":
            return max(g.width - self.config.righting.squeeze, 0.0)
        return 0.0

    def release_command(self, grasp_width: float | None = None) -> float:
        w = self.config.release_opening
        if self.config.release_margin is not None and grasp_width is not None:
            w = grasp_width + self.config.release_margin
        if w is None:
            return OPEN
        return width_command(w)

    def recover(self, obstacles: np.ndarray | None = None) -> Actions:
        """After a failure: open the gripper, move up a little, return to the observation pose (best effort)."""
        yield from self.set_gripper(OPEN)
        has = self.motion.set_obstacles(obstacles)
        up = _raise(self.tcp(), self.config.pregrasp_height)
        res = self.motion.plan_pose(up, self.qpos(), "screw", False, False)
        if res is not None:
            yield from self.follow(res)
        if self.config.return_to_observe:
            res = self.motion.plan_qpos(np.array(OBSERVE_QPOS[:7]), self.qpos(), has)
            if res is None:
                res = self.motion.plan_qpos(np.array(OBSERVE_QPOS[:7]), self.qpos(), False)
            if res is not None:
                yield from self.follow(res)

    # --- reachability (for the planner) ---------------------------------------------------------------
    def reachable(self, cloud: SegmentedCloud, object_id: int, T: np.ndarray) -> bool:
        """`planners.interfaces.StepReachability` from the robot's model and ``cloud`` alone: some grasp
        candidate of the object has collision-free joint solutions (IK, no path) at every pose target of
        its step (`_segments`: pre-grasp, grasp, lift, transit, place, retreat), the other objects' points
        as obstacles. A necessary condition for the
        step to plan: it catches the arm blocked by a tall stack beside the object or its target. An
        object without enough points to grasp is not judged (True)."""
        cfg = self.config
        pts, cls = cloud.object_points(object_id), cloud.classes.get(object_id, "?")
        if len(pts) < cfg.grasp.min_points or self.lying(cls, pts) or self.upside_down(cls, pts):
            return True  # too few points to judge; a fallen dish is set upright before its step runs
        try:
            candidates = grasp_candidates(cls, pts, self.tcp(), cfg.grasp)
        except GraspError:
            return False
        others = cloud.select((cloud.object_ids != TABLE_ID) & (cloud.object_ids != object_id))
        has_obstacles = self.motion.set_obstacles(others.points)
        q = self.qpos()
        T = np.asarray(T, dtype=np.float64)
        placed = se3.apply(T, pts.astype(np.float64))
        for g in candidates:
            segs = self._segments(g, T, pts, placed, others.points)
            if all(
                self.motion.reachable(s.target, q, has_obstacles and s.check_obstacles)
                for s in segs
                if s.kind == "pose"
            ):
                return True
        return False

    def lying(self, object_class: str, points: np.ndarray) -> LyingEstimate | None:
        """The estimate of a dish lying on its side, when `ExecutorConfig.right_lying` is on; else None."""
        if not self.config.right_lying or object_class not in DISH_CLASSES:
            return None
        return estimate_lying(points, self.config.righting)

    def upside_down(self, object_class: str, points: np.ndarray) -> UpsideDownEstimate | None:
        """The estimate of a dish standing on its rim, when `ExecutorConfig.right_lying` is on; else None.
        Callers ask `lying` first: a lying cup's points can pass for one on its rim."""
        if not self.config.right_lying or object_class not in DISH_CLASSES:
            return None
        return estimate_upside_down(points, self.config.righting)

    # --- one step -----------------------------------------------------------------------------------------
    def step_actions(
        self, cloud: SegmentedCloud, object_id: int, T: np.ndarray, step_index: int = 0
    ) -> Generator[np.ndarray, None, StepResult]:
        """Actions executing <object_id, T> from ``cloud``; returns the `StepResult` (generator value).
        A grasp that closed on nothing is retried (``grasp_retries``) from a fresh observation, with T
        corrected so that the object still goes to the same target if the fingers nudged it."""
        T = np.asarray(T, dtype=np.float64)
        result = yield from self._attempt(cloud, object_id, T, step_index)
        for _ in range(self.config.grasp_retries):
            new = result.cloud
            if result.reason != "not_grasped" or new is None:
                break
            old_pts, new_pts = cloud.object_points(object_id), new.object_points(object_id)
            if len(new_pts) < self.config.grasp.min_points:
                break
            target = se3.apply(T, bbox_centre(old_pts)[None])[0]
            T = T.copy()
            T[:3, 3] += target - se3.apply(T, bbox_centre(new_pts)[None])[0]
            cloud = new
            retry = yield from self._attempt(cloud, object_id, T, step_index)
            retry.retries = result.retries + 1
            retry.env_steps += result.env_steps
            retry.timings = {k: v + result.timings.get(k, 0.0) for k, v in retry.timings.items()}
            result = retry
        return result

    def _attempt(
        self, cloud: SegmentedCloud, object_id: int, T: np.ndarray, step_index: int
    ) -> Generator[np.ndarray, None, StepResult]:
        cfg = self.config
        t_start = time.perf_counter()
        self.motion.planning_time = self.observe_time = 0.0
        T = np.asarray(T, dtype=np.float64)
        cls = cloud.classes.get(object_id, "?")
        result = StepResult(False, "", step_index, int(object_id), cls, phase="plan")
        n_steps = 0

        def finish(ok: bool, reason: str) -> StepResult:
            result.ok, result.reason, result.env_steps = ok, reason, n_steps
            result.timings.update(
                planning=self.motion.planning_time,
                observe=self.observe_time,
                total=time.perf_counter() - t_start,
            )
            return result

        pts = cloud.object_points(object_id)
        if len(pts) < cfg.grasp.min_points:
            return finish(False, "no_points")
        lying = self.lying(cls, pts)
        upside = self.upside_down(cls, pts) if lying is None else None
        try:
            if lying is not None:
                candidates = [t for g in body_grasps(pts, lying, cfg.righting) for t in (g, g.flipped())]
            elif upside is not None:
                grasps = flip_grasps(pts, upside, PANDA_BASE[:2], cfg.righting)
                candidates = [t for g in grasps for t in (g, g.flipped())]
            else:
                candidates = grasp_candidates(cls, pts, self.tcp(), cfg.grasp)
            candidates = order_after_failures(
                candidates, self.failed_grasps.get(int(object_id), []), cfg.failed_grasp_radius
            )
        except GraspError as e:
            result.grasp = {"error": str(e)}
            return finish(False, "no_grasp")

        # every other object and the raised supports (a shelf) are obstacles; the table is not: mplib would
        # refuse grasps near it, and the arm never goes below its top
        others = cloud.select((cloud.object_ids != TABLE_ID) & (cloud.object_ids != object_id))
        candidates = self.clear_fingers_first(candidates, others.points)
        if upside is not None:  # half a turn about each grasp's approach
            moves = [(g, flip_transform(upside, g, cfg.righting)) for g in candidates]
        else:
            targets = [T] if lying is None else upright_transforms(lying, PANDA_BASE[:2], cfg.righting)
            moves = [(g, U) for U in targets for g in candidates]
        has_obstacles = self.motion.set_obstacles(others.points)

        chosen, segments, placed = None, None, None
        failed_segments: list[str] = []
        for g, U in [m for _ in range(max(cfg.dry_run_passes, 1)) for m in moves]:
            result.candidates_tried += 1
            if cfg.attach_held:
                self.attach_held(g)
            placed = se3.apply(U, pts.astype(np.float64))
            segs = self._segments(g, U, pts, placed, others.points)
            failed = self._dry_run(segs, has_obstacles)
            if failed is None:
                chosen, segments, T = g, segs, U
                break
            failed_segments.append(failed)
        if chosen is None:
            result.grasp = {"failed_segments": failed_segments}
            return finish(False, "unreachable")
        result.grasp = {
            "kind": chosen.kind,
            "tcp": se3.matrix_to_pose(chosen.tcp),
            "closing_yaw": chosen.closing_yaw,
            "width": chosen.width,
            "object_centre": chosen.object_centre,
            "place_tcp": se3.matrix_to_pose(T @ chosen.tcp),
        }
        if chosen.kind == "body":  # which one: turned about a lying dish's axis, or the approach's yaw
            result.grasp.update({k: chosen.info[k] for k in ("roll_deg", "yaw_deg") if k in chosen.info})

        failure = None
        for seg in segments:
            result.phase = seg.name
            q = self.qpos()
            res = seg.result
            moved = seg.start is None or np.max(np.abs(seg.start[:7] - q[:7])) > cfg.reuse_tolerance
            if moved or seg.name in cfg.measured_start:
                if seg.name == "return":  # the moved object is an obstacle now (at its prediction)
                    has_obstacles = self.motion.set_obstacles(np.concatenate([others.points, placed]))
                if seg.attach and cfg.attach_held:
                    self.attach_held(chosen)
                res = self._plan_segment(seg, q, has_obstacles and seg.check_obstacles)
                if res is None and not moved:
                    res = seg.result
                if res is None:
                    failure = f"plan_failed:{seg.name}"
                    break
            for a in self.follow(res):
                n_steps += 1
                yield a
            if seg.gripper_after is not None:
                for a in self.set_gripper(
                    seg.gripper_after, ramp_from=seg.ramp_from, ramp_steps=seg.ramp_steps
                ):
                    n_steps += 1
                    yield a
            if seg.name in ("approach", "lift", "transit"):
                width = self.gripper_width()
                result.gripper_width = width
                if width < max(0.0015, min(cfg.min_grasp_width, 0.5 * chosen.width)):
                    failure = "not_grasped" if seg.name == "approach" else "dropped"
                    self.failed_grasps.setdefault(int(object_id), []).append(chosen.tcp[:3, 3].copy())
                    break
            if seg.name == "lift" and cfg.reobserve_held and lying is None and upside is None:
                rise, hidden = self.hidden_part(cloud, object_id, chosen, T)
                if len(hidden):  # predicted with the rest of the dish from now on
                    result.hidden_rise = rise
                    T = se3.make_transform(np.eye(3), [0.0, 0.0, rise]) @ T
                    placed = se3.apply(T, np.concatenate([pts, hidden]))
                    raise_segments(segments, ("transit", "place", "retreat"), rise)
        if failure is not None:
            # put down whatever is held where it is and get the arm out of the cameras' view
            for a in self.recover(others.points):
                n_steps += 1
                yield a
            if cfg.verify:
                result.cloud = self.observe()
            return finish(False, failure)

        if lying is not None or upside is not None:  # set upright instead of the step: the caller plans again
            result.phase = "verify"
            result.cloud = after = self.observe()
            got = after.object_points(object_id)
            if len(got) < cfg.grasp.min_points:  # out of the cameras' view: not seen lying, nor standing
                return finish(False, "off_target")
            fallen = self.lying(cls, got) is not None or self.upside_down(cls, got) is not None
            return finish(False, "not_righted" if fallen else "righted")
        if cfg.verify:
            result.phase = "verify"
            after = self.observe()
            result.cloud = after
            got = after.object_points(object_id)
            if len(got) == 0:
                result.placement_error = float("inf")
                return finish(False, "off_target")
            result.placement_error = float(np.linalg.norm(bbox_centre(got) - bbox_centre(placed)))
            result.chamfer = chamfer_distance(got, placed, squared=False, reduction="mean", dtype=np.float32)
            if result.placement_error > cfg.target_tolerance:
                return finish(False, "off_target")
        result.phase = "done"
        return finish(True, "ok")

    def hidden_part(
        self, cloud: SegmentedCloud, object_id: int, grasp: Grasp, T: np.ndarray
    ) -> tuple[float, np.ndarray]:
        """The held dish's points seen now below its lowest point in ``cloud``, carried back with the hand to
        where they were at the grasp (hidden then by the dish it stood in, or hanging lower now because it
        turned in the fingers: either way they would meet the support first), and how far (m, >= 0) the
        place of <object_id, T> must go up for them (`ExecutorConfig.reobserve_held`); no points for
        non-revolved classes."""
        none = (0.0, np.zeros((0, 3)))
        if symmetry_order(cloud.classes.get(object_id, "")) != 0:
            return none
        held = self.observe().object_points(object_id).astype(np.float64)
        pts = cloud.object_points(object_id).astype(np.float64)
        if len(held) < self.config.grasp.min_points:
            return none
        held = se3.apply(grasp.tcp @ se3.invert(self.tcp()), held)
        hidden = held[held[:, 2] < pts[:, 2].min() - HIDDEN_MARGIN]
        if len(hidden) == 0:
            return none
        support = cloud.points[cloud.object_ids != object_id]
        placed = se3.apply(T, pts)
        axis = oriented_box(placed, revolved=True).centre[:2]
        seen = revolved_rest_shift(placed, support, axis)
        whole = revolved_rest_shift(np.concatenate([placed, se3.apply(T, hidden)]), support, axis)
        rise = 0.0 if seen is None or whole is None else max(0.0, whole - seen)
        return rise, hidden

    def preshape_opening(self, g: Grasp) -> float | None:
        """Finger opening (m) a rim pinch (`ExecutorConfig.rim_opening`) or a body grasp
        (`RightingConfig.preshape_clearance`) pre-shapes to at the pre-grasp, closing from there over
        ``soft_close_steps``; None where the fingers stay as they are."""
        cfg = self.config
        if g.kind == "body":
            return min(GRIPPER_MAX_OPENING, g.width + 2 * cfg.righting.preshape_clearance)
        if g.kind != "rim" or cfg.rim_opening is None or "rim_radius" not in g.info:
            return None
        return min(GRIPPER_MAX_OPENING, cfg.rim_opening * g.info["rim_radius"])

    def pregrasp_opening(self, g: Grasp) -> float:
        """Finger opening (m) on the descent to ``g``: the pre-shape, else fully open (an overestimate after
        a partial release, `release_margin`)."""
        opening = self.preshape_opening(g)
        return GRIPPER_MAX_OPENING if opening is None else opening

    def clear_fingers_first(self, candidates: list[Grasp], obstacles: np.ndarray) -> list[Grasp]:
        """``candidates`` with those whose fingers would descend onto ``obstacles`` (world points of the
        other objects; `ExecutorConfig.finger_clearance`) moved to the end, order otherwise kept."""
        cfg = self.config
        if cfg.finger_clearance is None:
            return list(candidates)
        return sorted(
            candidates,
            key=lambda g: fingers_blocked(
                g, self.pregrasp_opening(g), obstacles, cfg.pregrasp_height, cfg.finger_clearance
            ),
        )

    def _segments(self, g: Grasp, T: np.ndarray, pts: np.ndarray, placed: np.ndarray, others: np.ndarray):
        cfg = self.config
        place = T @ g.tcp
        hang = g.tcp[2, 3] - float(pts[:, 2].min())  # how far the held object reaches below the TCP
        # obstacles near the straight pick -> place corridor set the transit height
        a, b = bbox_centre(pts)[:2], bbox_centre(placed)[:2]
        radius = 0.5 * float(np.max(pts[:, :2].max(0) - pts[:, :2].min(0))) + cfg.corridor_margin
        near = others[_segment_distance(others[:, :2], a, b) < radius] if len(others) else others
        top = float(near[:, 2].max()) if len(near) else 0.0
        clear_z = top + cfg.transit_clearance + hang
        # lift straight up over everything near the corridor, so the transit cannot scrape a shelf wall
        # with the held object (which then slips along the fingers)
        lift_z = max(g.tcp[2, 3] + cfg.min_lift, clear_z)
        if g.kind == "body":  # turned upright in the transit: no point of the dish may reach the table
            reach = float(np.linalg.norm(pts - g.tcp[:3, 3], axis=1).max())
            lift_z = max(lift_z, float(pts[:, 2].min()) + reach + cfg.turn_clearance)
        transit_z = max(place[2, 3] + cfg.pregrasp_height, lift_z)
        checked = not cfg.unchecked_descents
        opening = self.preshape_opening(g)
        segs = [
            _Segment(
                "pregrasp",
                _raise(g.tcp, cfg.pregrasp_height),
                methods=("screw", "rrt"),
                gripper_after=None if opening is None else width_command(opening),
            ),
            _Segment(
                "approach",
                g.tcp,
                gripper_after=self.close_command(g),
                check_obstacles=checked,
                ramp_from=opening,
            ),
            _Segment("lift", _raise(g.tcp, lift_z - g.tcp[2, 3]), slowdown=cfg.lift_slowdown),
            _Segment(
                "transit",
                _raise(place, transit_z - place[2, 3]),
                methods=("screw", "rrt"),
                attach=True,
                slowdown=cfg.transit_slowdown,
            ),
            _Segment(
                "place",
                _raise(place, cfg.release_height),
                gripper_after=self.release_command(g.width),
                check_obstacles=checked,
                ramp_from=None if cfg.soft_release_steps is None else self.closed_opening(g),
                ramp_steps=cfg.soft_release_steps,
            ),
            _Segment("retreat", self._retreat(place), check_obstacles=checked),
        ]
        if cfg.return_to_observe:
            segs.append(_Segment("return", np.array(OBSERVE_QPOS[:7], dtype=np.float64), kind="qpos"))
        return segs

    def _retreat(self, place: np.ndarray) -> np.ndarray:
        """TCP target after a release at ``place``: ``pregrasp_height`` straight up, or back along the
        approach axis when the fingers point sideways (more than 45 deg from down: a dish set upright
        is held by a horizontal hand, whose open fingers would lift the dish's lip going up)."""
        cfg = self.config
        out = _raise(place, cfg.release_height)
        if place[2, 2] > -np.cos(np.pi / 4):
            out[:3, 3] -= cfg.pregrasp_height * place[:3, 2]
        else:
            out[2, 3] += cfg.pregrasp_height
        return out

    def _dry_run(self, segs: list[_Segment], obstacles: bool) -> str | None:
        """Plan every segment chained from the current joints; the first failing segment's name or None."""
        q = self.qpos()
        for seg in segs:
            if seg.name == "return":
                # planned for real after the place (its obstacles include the moved object)
                seg.start = None
                continue
            seg.start = q.copy()
            res = self._plan_segment(seg, q, obstacles and seg.check_obstacles)
            if res is None:
                return seg.name
            seg.result = res
            q = q.copy()
            q[:7] = res["position"][-1]
        return None
