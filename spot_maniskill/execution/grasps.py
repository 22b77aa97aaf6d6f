"""Grasps chosen from an object's segmented points only (no simulator poses), dispatched on the object class.

A grasp is a world-frame 4x4 pose of the Panda's ``panda_hand_tcp`` (columns: ortho, closing, approaching;
ManiSkill's ``Panda.build_grasp_pose`` convention), here always top-down (approaching = -z):

- **blocks** (any class name containing ``"block"``): the block's yaw and footprint come from the
  minimum-area rectangle of the xy projection of its points, its top from the highest points; the fingers
  close across the shorter side (the longer side too when it fits the gripper, as a fallback), the TCP
  ``block_depth`` below the top.
- **dishes** (``plate``, ``bowl``, ``cup``): centre and rim radius from a least-squares circle through the
  points of the top band (the vertical lip), the rim top from the highest points; the fingers pinch the lip
  on the far side from the robot base (closing axis radial; a pinch on the robot side knocks a bowl
  with the hand), the TCP ``rim_depth`` below the rim top where it pinches (`rim_top_at`: a dish resting
  tilted is lower on one side). A revolved dish's yaw cannot be seen
  in a cloud, so its collision wedges' seams cannot be aimed at; the fallbacks rotate around the rim, and last come
  pinches at the sides of the rim with the hand leaned back towards the robot (``rim_tilt_deg``), for
  dishes on tall stacks at the edge of the workspace that no vertical approach reaches.

Every grasp of a parallel gripper has a twin rotated 180 deg about the approach axis. `grasp_candidates`
returns both (and the fallbacks), ordered by the family's rank (``info["rank"]``: shorter side / far side
first), then by how far the TCP would have to turn from its current yaw; the executor takes the first one
whose whole pick-and-place motion plans (dry run), so joint-7 limits at the place pose are respected.

New object families: write ``fn(points, config, robot_xy) -> list[Grasp]`` and `register_grasp` it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from spot_maniskill import se3
from spot_maniskill.robot import PANDA_BASE
from spot_maniskill.shapes import RIM_BAND, fit_circle, rim_points

GRIPPER_MAX_OPENING = 0.08
"""Panda finger opening (m) when fully open."""

FINGER_WIDTH = 0.022
"""Panda finger extent (m) along the TCP's ortho axis (its collision boxes in ManiSkill's ``panda_v2``)."""
FINGER_DEPTH = 0.026
"""How far (m) a Panda finger's collision boxes reach outwards along the closing axis from its pad."""
FINGER_SPAN = (-0.045, 0.0095)
"""Extent (m) of a Panda finger along the TCP's approach axis (positive: beyond the TCP), tip included."""


class GraspError(ValueError):
    """No grasp can be computed from these points (too few, too wide, unknown class)."""


@dataclass(frozen=True)
class GraspConfig:
    block_depth: float = 0.025
    """TCP depth below a block's top (ManiSkill's FINGER_LENGTH); capped at half the block's height."""
    top_band: float = 0.004
    """Points within this of the highest point form a block's top face."""
    yaw_step_deg: float = 0.5
    """Angular resolution of the minimum-area rectangle search."""
    max_width: float = GRIPPER_MAX_OPENING - 0.006
    """Widest object side the fingers can close on (with clearance)."""
    rim_depth: float = 0.01
    """TCP depth of a pinch below the rim top where the fingers close (`rim_top_at`). On a plate's 2 cm lip
    the fingertips end 0.5 mm above the flare and the pads hold the lip's whole height
    (`benchmarks/plate_pinch.py`: 35 of 36 plate moves on target, 34 at 6.5 mm)."""
    lip_window: float = 0.003
    """Points within this (m) of the rim circle, radially, belong to the lip wall (inner or outer face)."""
    rim_sector: float = 0.02
    """The rim top of a pinch is measured on the lip wall within this arc length (m) either side of its
    rim angle (`rim_top_at`), where at least ``min_points`` are seen there."""
    rim_band: float = RIM_BAND
    """Points within this of a dish's rim top are used for the circle fit."""
    rim_wall: float = 0.004
    """Expected lip thickness (m): the finger opening of a rim pinch."""
    rim_fallback_deg: tuple[float, ...] = (
        30.0,
        -30.0,
        60.0,
        -60.0,
        90.0,
        -90.0,
        120.0,
        -120.0,
        150.0,
        -150.0,
        180.0,
    )
    """Alternative rim angles (from the far side) tried after the far-side pinch, round to the near side:
    the far rim of a dish at the edge of the workspace is out of the arm's reach."""
    rim_tilt_deg: tuple[float, ...] = (20.0, 35.0)
    """Last fallbacks: the pinches at rim angles whose tangent points away from the robot (``|sin| >=
    0.5`` of the fallback angle) with the approach axis leaned by these angles about the closing axis,
    fingertips away from the robot. The pads stay parallel to the lip (the closing axis is still radial)
    and the vertical descent slides them along it; the wrist moves ~0.2 m x sin(tilt) towards the base."""
    square_tolerance: float = 0.005
    """Footprint sides closer than this count as equally good to close across."""
    min_points: int = 10


@dataclass(frozen=True)
class Grasp:
    """One top-down grasp, with what was estimated about the object (world frame)."""

    tcp: np.ndarray
    """4x4 TCP pose at the grasp."""
    kind: str
    """"top_down" (blocks) or "rim" (dishes)."""
    width: float
    """Expected finger opening when closed on the object (m)."""
    object_centre: np.ndarray
    """Estimated centre of the object's bounding box (3,)."""
    object_extents: np.ndarray
    """Estimated extents in the grasp frame: along ortho (TCP x), closing (TCP y), height (3,)."""
    top: float
    bottom: float
    info: dict = field(default_factory=dict)

    @property
    def closing_yaw(self) -> float:
        return closing_yaw(self.tcp)

    def flipped(self) -> Grasp:
        """The same grasp turned 180 deg about the approach axis."""
        return replace(self, tcp=self.tcp @ se3.make_transform(se3.rot_z(np.pi)))

    def object_in_tcp(self) -> np.ndarray:
        """Assumed pose (4x4) of the object's estimated centre frame in the TCP frame once grasped: the
        upright grasp frame's axes (`upright_frame`: a leaned grasp does not tilt the held dish), at the
        estimated centre."""
        return se3.invert(self.tcp) @ upright_frame(self.tcp, self.object_centre)


# --- estimators -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BlockEstimate:
    centre: np.ndarray
    """Footprint-rectangle centre in xy, half-way between top and bottom in z."""
    yaw: float
    """Yaw of the rectangle's first side (mod pi/2, in [-pi/4, pi/4))."""
    extents: np.ndarray
    """(side along yaw, side along yaw + 90 deg, height)."""
    top: float
    bottom: float


def min_area_rectangle(xy: np.ndarray, step_deg: float = 0.5) -> tuple[float, np.ndarray, np.ndarray]:
    """Minimum-area enclosing rectangle of 2-D points: (yaw in [-pi/4, pi/4), centre (2,), sides (2,)).

    Coarse sweep over [0, 90) deg of the points' convex hull, then a fine sweep around the best angle."""
    pts = _hull_points(np.asarray(xy, dtype=np.float64))

    def sweep(angles):
        c, s = np.cos(angles), np.sin(angles)
        u = pts @ np.stack([c, s])  # (N, A): coordinate along the side at angle a
        v = pts @ np.stack([-s, c])
        area = (u.max(0) - u.min(0)) * (v.max(0) - v.min(0))
        return angles[int(np.argmin(area))]

    a = sweep(np.deg2rad(np.arange(0.0, 90.0, step_deg)))
    fine = step_deg / 20
    a = sweep(a + np.deg2rad(np.arange(-step_deg, step_deg + fine, fine)))
    a = float(se3.wrap_angle(a * 4) / 4)  # mod 90 deg into [-45, 45)
    c, s = np.cos(a), np.sin(a)
    u, v = pts @ np.array([c, s]), pts @ np.array([-s, c])
    cu, cv = (u.max() + u.min()) / 2, (v.max() + v.min()) / 2
    centre = cu * np.array([c, s]) + cv * np.array([-s, c])
    return a, centre, np.array([u.max() - u.min(), v.max() - v.min()])


def _hull_points(xy: np.ndarray) -> np.ndarray:
    if len(xy) < 4:
        return xy
    try:
        from scipy.spatial import ConvexHull

        return xy[ConvexHull(xy).vertices]
    except Exception:  # degenerate (collinear) input: use all points
        return xy


def estimate_block(points: np.ndarray, config: GraspConfig = GraspConfig()) -> BlockEstimate:
    """Yaw, footprint and height of an upright box from its (partial) points."""
    points = _check_points(points, config)
    top = float(np.percentile(points[:, 2], 99.5))
    bottom = float(points[:, 2].min())
    yaw, centre, sides = min_area_rectangle(points[:, :2], config.yaw_step_deg)
    return BlockEstimate(
        np.array([centre[0], centre[1], (top + bottom) / 2]),
        yaw,
        np.array([sides[0], sides[1], top - bottom]),
        top,
        bottom,
    )


@dataclass(frozen=True)
class DishEstimate:
    centre: np.ndarray
    """Axis position in xy, half-way between rim top and bottom in z."""
    rim_radius: float
    """Radius of the circle through the top band (about the middle of the lip wall)."""
    top: float
    """The rim's highest point (99.5th height percentile)."""
    bottom: float


def estimate_dish(points: np.ndarray, config: GraspConfig = GraspConfig()) -> DishEstimate:
    """Centre, rim radius and height of an upright revolved dish from its (partial) points."""
    points = _check_points(points, config)
    top, band = rim_points(points, config.rim_band)
    if len(band) < config.min_points:
        band = points
    centre, r = fit_circle(band[:, :2])
    bottom = float(points[:, 2].min())
    return DishEstimate(np.array([centre[0], centre[1], (top + bottom) / 2]), r, top, bottom)


def rim_top_at(
    points: np.ndarray, est: DishEstimate, angle: float, config: GraspConfig = GraspConfig()
) -> float:
    """Height of the rim top at rim angle ``angle``: the 99.5th height percentile of the lip wall's points
    within ``rim_sector`` of arc either side; the whole rim's top where fewer than ``min_points`` are seen
    there. A dish resting tilted (a plate on a bowl's rim leans ~4 deg) has its lip 1-1.5 cm lower on one
    side than on the other: a pinch measured from the whole rim's top holds only the top few millimetres
    of a low-side lip, and the plate swings out of it."""
    points = np.asarray(points, dtype=np.float64)
    offset = points[:, :2] - est.centre[:2]
    radial = np.linalg.norm(offset, axis=1)
    turn = np.abs(se3.wrap_angle(np.arctan2(offset[:, 1], offset[:, 0]) - angle))
    wall = points[
        (np.abs(radial - est.rim_radius) <= config.lip_window) & (turn * est.rim_radius <= config.rim_sector),
        2,
    ]
    if len(wall) < config.min_points:
        return est.top
    return float(np.percentile(wall, 99.5))


def _check_points(points: np.ndarray, config: GraspConfig) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) < config.min_points:
        raise GraspError(f"only {len(points)} points (need {config.min_points})")
    return points


# --- poses ----------------------------------------------------------------------------------------------
def top_down_tcp(position: np.ndarray, closing_yaw_rad: float) -> np.ndarray:
    """TCP 4x4 approaching straight down with the fingers closing along (cos a, sin a, 0)."""
    closing = np.array([np.cos(closing_yaw_rad), np.sin(closing_yaw_rad), 0.0])
    approaching = np.array([0.0, 0.0, -1.0])
    ortho = np.cross(closing, approaching)
    return se3.make_transform(np.stack([ortho, closing, approaching], axis=1), np.asarray(position, float))


def tilted_tcp(tcp: np.ndarray, tilt_rad: float, away_xy: np.ndarray) -> np.ndarray:
    """``tcp`` (top-down) turned by ``tilt_rad`` about its closing axis so that the approach axis leans
    towards ``away_xy`` (the fingertips further from the robot than the wrist)."""
    turned = tcp @ se3.make_transform(se3.rot_y(tilt_rad))
    if float(turned[:2, 2] @ np.asarray(away_xy)[:2]) < 0:
        turned = tcp @ se3.make_transform(se3.rot_y(-tilt_rad))
    return turned


def upright_frame(tcp: np.ndarray, position: np.ndarray) -> np.ndarray:
    """The top-down TCP frame with the same closing yaw as ``tcp`` (z down), at ``position``: how the
    held object's box is oriented under a tilted grasp."""
    return top_down_tcp(position, closing_yaw(tcp))


def closing_yaw(tcp: np.ndarray) -> float:
    """Yaw of the TCP's closing (y) axis projected on the table plane."""
    return float(np.arctan2(tcp[1, 1], tcp[0, 1]))


def yaw_alternatives(tcp: np.ndarray, order: int = 2) -> list[np.ndarray]:
    """The TCP pose turned by multiples of 2 pi / order about its approach axis (order 2: the 180 deg twin)."""
    return [tcp @ se3.make_transform(se3.rot_z(2 * np.pi * k / order)) for k in range(order)]


# --- per-class grasp families ------------------------------------------------------------------------------
GraspFn = Callable[[np.ndarray, GraspConfig, np.ndarray], list[Grasp]]


def block_grasps(points: np.ndarray, config: GraspConfig, robot_xy: np.ndarray) -> list[Grasp]:
    """Top-down grasps across the shorter side of the footprint (then the longer one if it fits)."""
    est = estimate_block(points, config)
    depth = min(config.block_depth, 0.5 * est.extents[2])
    position = np.array([est.centre[0], est.centre[1], est.top - depth])
    out = []
    # closing across side k: the fingers close along that side's direction
    sides = ((est.extents[0], est.extents[1], est.yaw), (est.extents[1], est.extents[0], est.yaw + np.pi / 2))
    narrow = min(est.extents[0], est.extents[1])
    for width, other, yaw in sides:
        if width > config.max_width:
            continue
        # near-square footprints: both sides rank equal, so the yaw nearest the wrist wins
        rank = 0 if width <= narrow + config.square_tolerance else 1
        tcp = top_down_tcp(position, yaw)
        out.append(
            Grasp(
                tcp,
                "top_down",
                float(width),
                est.centre,
                np.array([other, width, est.extents[2]]),
                est.top,
                est.bottom,
                {"rank": rank, "block_yaw": est.yaw, "sides": est.extents[:2].tolist()},
            )
        )
    if not out:
        raise GraspError(f"block footprint {np.round(est.extents[:2], 3).tolist()} is wider than the gripper")
    return out


def rim_grasps(points: np.ndarray, config: GraspConfig, robot_xy: np.ndarray) -> list[Grasp]:
    """Top-down pinches of the lip: far side from the robot first, then the fallback angles, then the
    leaned pinches at the sides (``rim_tilt_deg``)."""
    est = estimate_dish(points, config)
    away = est.centre[:2] - np.asarray(robot_xy, dtype=np.float64)[:2]
    base_angle = float(np.arctan2(away[1], away[0]))
    d = 2 * est.rim_radius
    upright = []  # (tcp, rim angle, tilt)
    for offset in (0.0, *config.rim_fallback_deg):
        a = base_angle + np.deg2rad(offset)
        z = rim_top_at(points, est, a, config) - config.rim_depth
        position = np.array([*(est.centre[:2] + est.rim_radius * np.array([np.cos(a), np.sin(a)])), z])
        upright.append((top_down_tcp(position, a), a, 0.0))
    leaned = [
        (tilted_tcp(tcp, np.deg2rad(tilt), away), a, tilt)
        for tilt in config.rim_tilt_deg
        for tcp, a, _ in upright
        if abs(np.sin(a - base_angle)) >= 0.5
    ]
    poses = upright + leaned
    return [
        Grasp(
            tcp,
            "rim",
            config.rim_wall,
            est.centre,
            np.array([d, d, est.top - est.bottom]),
            est.top,
            est.bottom,
            {"rank": rank, "rim_radius": est.rim_radius, "rim_angle": a, "tilt_deg": tilt},
        )
        for rank, (tcp, a, tilt) in enumerate(poses)
    ]


DISH_CLASSES = ("plate", "bowl", "cup")
_REGISTRY: list[tuple[Callable[[str], bool], GraspFn]] = [
    (lambda c: "block" in c, block_grasps),
    (lambda c: c in DISH_CLASSES, rim_grasps),
]


def register_grasp(matches: Callable[[str], bool] | str, fn: GraspFn) -> None:
    """Add a grasp family for classes matching ``matches`` (a predicate or an exact class name); it takes
    precedence over the built-in ones."""
    pred = (lambda c, name=matches: c == name) if isinstance(matches, str) else matches
    _REGISTRY.insert(0, (pred, fn))


def grasp_family(object_class: str) -> GraspFn:
    for pred, fn in _REGISTRY:
        if pred(object_class):
            return fn
    raise GraspError(f"no grasp family for class {object_class!r}")


def grasp_candidates(
    object_class: str,
    points: np.ndarray,
    current_tcp: np.ndarray | None = None,
    config: GraspConfig = GraspConfig(),
    robot_xy: np.ndarray | tuple[float, float] = PANDA_BASE[:2],
) -> list[Grasp]:
    """All grasps of one object with their 180 deg twins, ordered by the family's rank, then nearest to the
    current TCP yaw (so the wrist turns as little as possible). Raises `GraspError` when there is none."""
    base = grasp_family(object_class)(np.asarray(points), config, np.asarray(robot_xy, dtype=np.float64))
    ref = closing_yaw(current_tcp) if current_tcp is not None else 0.0
    out = [t for g in base for t in (g, g.flipped())]
    return sorted(out, key=lambda t: (t.info.get("rank", 0), abs(float(se3.wrap_angle(t.closing_yaw - ref)))))


def fingers_blocked(
    grasp: Grasp, opening: float, points: np.ndarray, descent: float, margin: float, steps: int = 7
) -> bool:
    """Whether any of ``points`` (world, other objects) lies within ``margin`` of the volume the fingers
    sweep: opened to ``opening`` (m) on the straight vertical descent from ``descent`` above ``grasp``, then
    closing to the grasp's width. That is what the motion planner's voxelised, inflated obstacle points
    let through: the outer finger of a bowl's pinch coming down inside a cup that stands 2 cm from the
    lip, then dragging the cup's wall along as it closes."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        return False
    outer = 0.5 * opening + FINGER_DEPTH + margin
    for dz in np.linspace(0.0, descent, steps):
        tcp = np.array(grasp.tcp, dtype=np.float64, copy=True)
        tcp[2, 3] += dz
        inner = (0.5 * grasp.width if dz == 0.0 else 0.5 * opening) - margin
        x, y, z = se3.apply(se3.invert(tcp), points).T
        inside = (
            (np.abs(x) <= 0.5 * FINGER_WIDTH + margin)
            & (np.abs(y) >= inner)
            & (np.abs(y) <= outer)
            & (z >= FINGER_SPAN[0] - margin)
            & (z <= FINGER_SPAN[1] + margin)
        )
        if inside.any():
            return True
    return False


def order_after_failures(
    candidates: list[Grasp], failed_tcps: list[np.ndarray], radius: float
) -> list[Grasp]:
    """``candidates`` with those whose TCP lies within ``radius`` of a failed grasp's TCP position moved
    to the end (order otherwise kept): a pinch that closed on nothing (say on a dish's collision seam,
    which the cloud cannot show) would fail again at the same spot."""
    if not failed_tcps:
        return list(candidates)
    failed = np.asarray(failed_tcps, dtype=np.float64).reshape(-1, 3)

    def near(g: Grasp) -> bool:
        return bool(np.min(np.linalg.norm(failed - g.tcp[:3, 3], axis=1)) < radius)

    return sorted(candidates, key=near)
