"""Setting a revolved dish that lies on its side, or a cup upside down, upright again, from its segmented
points only.

Every dish grasp is a top-down pinch of an upright lip (`grasps.rim_grasps`), so a cup that was dropped and
lies on its side could never be picked again. The executor (`ExecutorConfig.right_lying`) instead grasps
it across its body, turns it upright in the hand and puts it down where it lay; the closed loop then plans
again from the new observation. Three pieces:

- `estimate_lying`: a dish lies when its upper surface seen from above is a ridge (the height map curves
  down across it; an upright dish, open at the top, is a crater) and its axis leans more than
  ``min_lean_deg`` from vertical. The axis is first the direction least represented in the surface
  normals (a surface of revolution's normals are perpendicular to its axis, up to the flare's slope; the
  end faces are left out), then the line through the centres of circles fitted to two cross-sections.
  The open end is the higher one: the lip is wider than the foot, so the axis of a dish resting on its
  flare rises towards the lip.
- `body_grasps`: the fingers close across the body at ``body_fraction`` of its length from the foot, the
  approach square to the axis, turned about it by each of ``rolls_deg`` and leaned by ``lean_deg`` (the
  palm clear of the wider lip end), the TCP ``axis_offset`` from the axis (the pads reach past the widest
  line of the section).
- `upright_transforms`: the rigid transforms that take the dish from where it lies to upright, its foot
  ``drop`` above the lowest point seen (the support it lies on), centred where its middle was, turned so
  the fingers point away from the robot (the hand is horizontal then; ``yaws_deg`` are the alternatives).
- `estimate_upside_down`, `flip_grasps`, `flip_transform`: a cup standing on its rim (seen from above its
  top is a disc, not a ring, and it is wider lower down) is gripped across its body with the hand
  horizontal, pointing away from the robot, and turned half a turn about the approach.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from spot_maniskill import se3
from spot_maniskill.execution.grasps import GRIPPER_MAX_OPENING, Grasp, GraspError
from spot_maniskill.shapes import fit_circle


@dataclass(frozen=True)
class RightingConfig:
    normal_radius: float = 0.012
    """Neighbourhood (m) of the per-point normal estimate (PCA of the neighbours)."""
    height_cell: float = 0.005
    """Cell (m) of the height map (highest point per cell) whose curvature says ridge or crater."""
    max_ridge_curvature: float = -15.0
    """A lying dish's height map curves down across its body by at least this much (1/m; about -1/radius:
    -20 to -45 on lying cups); the height maps of upright plates, bowls and cups curve up (+5 to +200)."""
    end_face_cos: float = 0.7
    """Points whose normal lies within 45 deg of the axis estimate (the foot's face, the rim) are left out of
    the next estimate."""
    min_lean_deg: float = 45.0
    """The axis leans at least this far from vertical."""
    end_fraction: float = 0.2
    """The first and last fifth of the points along the axis are its ends (the higher one is the lip)."""
    body_fraction: float = 0.38
    """Where along the body the fingers close, from the foot: the section there (6.4 cm across on a cup)
    leaves the open fingers 8 mm a side, and once upright the TCP is that high above the foot (the palm,
    6.3 cm wide about the TCP, must clear the table)."""
    lean_deg: float = 12.0
    """The grasp is turned by this about its closing axis, the palm's edge over the wider (lip) end rising:
    square to the axis, the palm (3.7 cm above the TCP, 6.3 cm wide along the axis) would press on a cup's
    body 3 cm further towards the lip, where it is 6 mm wider."""
    rolls_deg: tuple[float, ...] = (0.0, 20.0, -20.0, 35.0, -35.0)
    """Turns of the grasp about the dish's axis, the approach tilted sideways from straight down, in the
    order tried: the section is round, so each closes across the same diameter and the palm keeps its
    clearance; the arm reaches some lying cups only tilted (far from the robot, or with the lip towards it).
    The lower finger comes nearer the table the further the turn: at 35 deg its pad's centre passes about
    1.5 cm above it on a cup."""
    slice_half_width: float = 0.008
    """Points within this (m, along the axis) of a cross-section give its circle fit."""
    section_fractions: tuple[float, float] = (0.25, 0.6)
    """Cross-sections (fractions of the length from the foot) whose circle centres give the axis line:
    both on the flare, clear of the foot's face and of the lip, where the inside shows through the
    opening."""
    axis_offset: float = -0.003
    """The TCP this far above the axis (negative: below): the pads reach past the section's widest line,
    which the fit places up to 3 mm high on a partly seen body."""
    preshape_clearance: float = 0.008
    """The fingers pre-shape to the section's diameter plus this a side and close from there slowly
    (`ExecutorConfig.soft_close_steps`): closed from fully open in one step, the first finger to touch
    rolls the lying cup away."""
    squeeze: float = 0.012
    """The fingers close to the section's diameter less this: the gripper's PD pushes each pad with ~6 N
    (stiffness 1000 N/m), enough to hold a 47 g cup, where closing fully (100 N) pushes them through the
    wall."""
    width_clearance: float = 0.006
    """The section's diameter plus this must fit the open gripper."""
    drop: float = 0.012
    """Foot height (m) above the support at the place target (the executor's release height adds to it):
    the hand is horizontal with its 6.3 cm wide palm centred on the TCP, so the TCP must stay high enough
    for the palm to clear the table."""
    yaws_deg: tuple[float, ...] = (0.0, 30.0, -30.0, 60.0, -60.0)
    """Directions the fingers may point at the place, from straight away from the robot."""
    min_points: int = 30
    top_slab: float = 0.005
    """Points within this (m) of a standing dish's top are its top face (a cup upside down: the foot, a disc)
    or its rim (upright: a ring round the opening)."""
    min_disc_fraction: float = 0.1
    """A top face with at least this fraction of its points within half its fitted radius of the centre is a
    disc (a filled disc: 0.25; a rim ring: 0)."""
    flip_height_fraction: float = 0.7
    """An upside-down cup is gripped this far up its height from the support (towards its foot, where it is
    narrower): the hand horizontal, its 6.3 cm wide palm clear of the table."""
    flip_palm_clearance: float = 0.004
    """The TCP this far short of the cup's axis (towards the palm), so that the palm, 3.7 cm behind the TCP,
    clears the wider lip below it."""
    flip_yaws_deg: tuple[float, ...] = (0.0, 30.0, -30.0)
    """Directions of the horizontal approach to an upside-down cup, from straight away from the robot."""


@dataclass(frozen=True)
class LyingEstimate:
    axis: np.ndarray
    """Unit axis from the foot towards the open end (world)."""
    up: np.ndarray
    """Unit vector perpendicular to the axis, in the vertical plane through it, pointing up."""
    foot: np.ndarray
    """Point on the axis at the foot end (world)."""
    length: float
    """Extent of the points along the axis (m)."""
    support_z: float
    """Lowest point seen: what the dish lies on."""


def surface_normals(points: np.ndarray, radius: float) -> np.ndarray:
    """(N, 3) unit normals (sign arbitrary) from the PCA of each point's neighbours within ``radius``."""
    tree = cKDTree(points)
    out = np.zeros_like(points)
    for i, nb in enumerate(tree.query_ball_point(points, radius)):
        if len(nb) < 3:
            continue
        q = points[nb] - points[nb].mean(0)
        out[i] = np.linalg.eigh(q.T @ q)[1][:, 0]
    return out


def height_map_curvature(points: np.ndarray, cell: float) -> np.ndarray:
    """Eigenvalues (ascending, 1/m) of the Hessian of a quadratic fitted to the highest point per xy cell."""
    keys = np.floor(points[:, :2] / cell).astype(np.int64)
    order = np.lexsort((-points[:, 2], keys[:, 1], keys[:, 0]))
    k = keys[order]
    first = np.ones(len(k), dtype=bool)
    first[1:] = np.any(k[1:] != k[:-1], axis=1)
    top = points[order[first]]
    xy = top[:, :2] - top[:, :2].mean(0)
    A = np.column_stack([np.ones(len(top)), xy, xy[:, 0] ** 2, xy[:, 0] * xy[:, 1], xy[:, 1] ** 2])
    c = np.linalg.lstsq(A, top[:, 2], rcond=None)[0]
    return np.linalg.eigvalsh(np.array([[2 * c[3], c[4]], [c[4], 2 * c[5]]]))


def estimate_lying(points: np.ndarray, config: RightingConfig = RightingConfig()) -> LyingEstimate | None:
    """The axis, foot and support of a revolved dish lying on its side; None when it is not lying."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) < config.min_points:
        return None
    if height_map_curvature(points, config.height_cell).min() > config.max_ridge_curvature:
        return None
    normals = surface_normals(points, config.normal_radius)
    side = np.ones(len(points), dtype=bool)
    for _ in range(3):  # the end faces' normals lie along the axis: leave them out and estimate again
        axis = np.linalg.eigh(normals[side].T @ normals[side])[1][:, 0]
        side = np.abs(normals @ axis) < config.end_face_cos
    if abs(axis[2]) > np.cos(np.deg2rad(config.min_lean_deg)):
        return None
    s = (points - points.mean(0)) @ axis
    lo, hi = np.percentile(s, [2.0, 98.0])
    span = hi - lo
    low_end = points[s <= lo + config.end_fraction * span, 2].max()
    high_end = points[s >= hi - config.end_fraction * span, 2].max()
    if low_end > high_end:
        axis, s, lo, hi = -axis, -s, -hi, -lo
    # the axis line: through the centres of circles fitted to two cross-sections of the body
    mean = points.mean(0)
    centres = []
    for at in config.section_fractions:
        up, side = _across(axis)
        rel = points[np.abs(s - (lo + at * span)) <= config.slice_half_width] - mean
        if len(rel) < 10:
            return None
        c, _ = fit_circle(np.column_stack([rel @ side, rel @ up]))
        centres.append(mean + (lo + at * span) * axis + c[0] * side + c[1] * up)
    axis = (centres[1] - centres[0]) / np.linalg.norm(centres[1] - centres[0])
    up, _ = _across(axis)
    s = (points - centres[0]) @ axis
    lo, hi = np.percentile(s, [2.0, 98.0])
    foot = centres[0] + lo * axis
    return LyingEstimate(axis, up, foot, float(hi - lo), float(points[:, 2].min()))


@dataclass(frozen=True)
class UpsideDownEstimate:
    centre: np.ndarray
    """(x, y) of the dish's axis (world)."""
    top_z: float
    """Its highest point: the foot, now on top."""
    support_z: float
    """Its lowest point seen: what its rim rests on."""


def estimate_upside_down(
    points: np.ndarray, config: RightingConfig = RightingConfig()
) -> UpsideDownEstimate | None:
    """The axis and extent of a revolved dish standing on its rim (its foot on top); None otherwise. Seen from
    above, an upright dish's top is the ring of its rim, an upside-down one's the disc of its foot; and an
    upside-down dish is narrower at the top than lower down (it flares towards the rim)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) < config.min_points:
        return None
    top, bottom = float(points[:, 2].max()), float(points[:, 2].min())
    slab = points[points[:, 2] >= top - config.top_slab]
    if len(slab) < 10:
        return None
    centre, radius = fit_circle(slab[:, :2])
    near_axis = np.linalg.norm(slab[:, :2] - centre, axis=1) < 0.5 * radius
    if near_axis.mean() < config.min_disc_fraction:
        return None  # a ring: the rim of an upright dish
    low = points[points[:, 2] <= bottom + 0.25 * (top - bottom)]
    if len(low) < 10 or fit_circle(low[:, :2])[1] <= radius:
        return None  # not wider lower down
    return UpsideDownEstimate(centre, top, bottom)


def flip_grasps(
    points: np.ndarray,
    est: UpsideDownEstimate,
    robot_xy: np.ndarray,
    config: RightingConfig = RightingConfig(),
) -> list[Grasp]:
    """Grasps across the body of an upside-down dish with the hand horizontal, one per ``flip_yaws_deg``
    (their 180 deg twins come from `Grasp.flipped`): the fingers close horizontally ``flip_height_fraction``
    up the dish, so that turning the hand half a turn about its approach sets the dish upright. Raises
    `GraspError` when the section is wider than the open gripper."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    z = est.support_z + config.flip_height_fraction * (est.top_z - est.support_z)
    section = points[np.abs(points[:, 2] - z) <= config.slice_half_width]
    if len(section) < 10:
        raise GraspError(f"only {len(section)} points at the body section of an upside-down dish")
    _, radius = fit_circle(section[:, :2])
    width = 2.0 * radius
    if width + config.width_clearance > GRIPPER_MAX_OPENING:
        raise GraspError(f"upside-down dish {width:.3f} m across, wider than the open gripper")
    away = est.centre - np.asarray(robot_xy, dtype=np.float64)[:2]
    base = float(np.arctan2(away[1], away[0]))
    centre = np.array([est.centre[0], est.centre[1], z])
    height = est.top_z - est.support_z
    out = []
    for rank, deg in enumerate(config.flip_yaws_deg):
        a = base + np.deg2rad(deg)
        approach = np.array([np.cos(a), np.sin(a), 0.0])
        closing = np.array([-np.sin(a), np.cos(a), 0.0])
        tcp = se3.make_transform(
            np.stack([np.cross(closing, approach), closing, approach], axis=1),
            centre - config.flip_palm_clearance * approach,
        )
        out.append(
            Grasp(
                tcp,
                "body",
                float(width),
                np.array([est.centre[0], est.centre[1], est.support_z + 0.5 * height]),
                np.array([width, width, height]),
                est.top_z,
                est.support_z,
                {"rank": rank, "upside_down": True, "yaw_deg": deg},
            )
        )
    return out


def flip_transform(
    est: UpsideDownEstimate, grasp: Grasp, config: RightingConfig = RightingConfig()
) -> np.ndarray:
    """The rigid transform (4x4, world) turning the upside-down dish half a turn about ``grasp``'s horizontal
    approach axis through its middle: it stands upright where it stood, its foot ``drop`` above the support."""
    middle = np.array([est.centre[0], est.centre[1], 0.5 * (est.top_z + est.support_z)])
    a = grasp.tcp[:3, 2]
    R = 2.0 * np.outer(a, a) - np.eye(3)  # half a turn about a
    U = se3.make_transform(R, middle - R @ middle)
    U[2, 3] += config.drop
    return U


def _across(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(up, side): unit vectors perpendicular to ``axis``, ``up`` in the vertical plane through it."""
    up = np.array([0.0, 0.0, 1.0]) - axis[2] * axis
    up /= np.linalg.norm(up)
    return up, np.cross(axis, up)


def _frame(x: np.ndarray, z: np.ndarray, origin: np.ndarray) -> np.ndarray:
    return se3.make_transform(np.stack([x, np.cross(z, x), z], axis=1), origin)


def body_grasps(
    points: np.ndarray, est: LyingEstimate, config: RightingConfig = RightingConfig()
) -> list[Grasp]:
    """The grasps across the body of a lying dish, one per ``rolls_deg`` (their 180 deg twins come from
    `Grasp.flipped`). Raises `GraspError` when the section is wider than the open gripper."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    s = (points - est.foot) @ est.axis
    at = config.body_fraction * est.length
    section = points[np.abs(s - at) <= config.slice_half_width]
    if len(section) < 10:
        raise GraspError(f"only {len(section)} points at the body section of a lying dish")
    side = np.cross(est.axis, est.up)
    centre = est.foot + at * est.axis
    _, radius = fit_circle(np.column_stack([(section - centre) @ side, (section - centre) @ est.up]))
    width = 2.0 * radius
    if width + config.width_clearance > GRIPPER_MAX_OPENING:
        raise GraspError(f"lying dish {width:.3f} m across, wider than the open gripper")
    # TCP axes: ortho along the dish's axis, closing across it, approaching down onto it; rolled about the
    # axis, offset along the approach, then leaned
    on_axis = se3.make_transform(np.stack([est.axis, side, -est.up], axis=1), centre)
    offset_and_lean = se3.make_transform(translation=[0.0, 0.0, -config.axis_offset]) @ se3.make_transform(
        se3.rot_y(np.deg2rad(config.lean_deg))
    )
    middle = est.foot + 0.5 * est.length * est.axis
    return [
        Grasp(
            on_axis @ se3.make_transform(se3.rot_x(np.deg2rad(roll))) @ offset_and_lean,
            "body",
            float(width),
            middle,
            np.array([est.length, width, width]),
            float(points[:, 2].max()),
            float(points[:, 2].min()),
            {"rank": rank, "lying": True, "roll_deg": roll},
        )
        for rank, roll in enumerate(config.rolls_deg)
    ]


def upright_transforms(
    est: LyingEstimate, robot_xy: np.ndarray, config: RightingConfig = RightingConfig()
) -> list[np.ndarray]:
    """Rigid transforms (4x4, world) taking the lying dish upright onto its support, one per
    ``yaws_deg``: its axis vertical, the foot ``drop`` above the support under where its middle was, and
    the dish turned so that the body grasp's approach (``-up``) points horizontally away from the robot."""
    middle = est.foot + 0.5 * est.length * est.axis
    now = _frame(est.up, est.axis, est.foot)
    away = middle[:2] - np.asarray(robot_xy, dtype=np.float64)[:2]
    base = float(np.arctan2(away[1], away[0]))
    out = []
    for deg in config.yaws_deg:
        a = base + np.deg2rad(deg)
        x = -np.array([np.cos(a), np.sin(a), 0.0])  # up -> x; the approach -up -> away from the robot
        target = _frame(
            x, np.array([0.0, 0.0, 1.0]), np.array([middle[0], middle[1], est.support_z + config.drop])
        )
        out.append(target @ se3.invert(now))
    return out
