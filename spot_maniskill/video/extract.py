"""Single-object moves from a recorded RGB-D episode, read from its files alone (never ``ground_truth.npz``).

1. Object masks per frame from the segmentation stream and its labels (the stand-in for an open-vocabulary
   segmenter); robot pixels carry robot labels, so they are in no object's mask.
2. Lucas-Kanade tracks per object and camera (`tracking`).
3. Each object's speed per frame: the median 3D displacement of its tracks between consecutive frames
   (lifted with depth and calibration); stationary and moving periods with hysteresis (`periods`). A
   rest with the object held (hanging in the air, ``max_support_gap``; or with the gripper's pixels against
   it through the rest: the arm paused while carrying it, or closed on it and waited before the lift) does
   not end its movement. A movement is not a move when the object's pixels seen at both its ends keep their depth
   (``static_depth_fraction``: the arm or a block set on top hid part of a resting object, which shifts
   its visible centroid and tracks), or when its estimated transform (step 4) shifts the object by less
   than ``min_displacement`` and turns it by less than ``min_rotation_deg`` (an object whose top is
   uncovered, or whose edge tracks are dragged by a neighbour moving past, seems to move but keeps its
   place).
4. The transform of each movement: the tracks that span it give 3D correspondences between its last
   stationary frame and the first one after it, fitted by RANSAC + SVD; with too few, the centroid shift of
   the object's fused cloud starts it. ICP on the object's segmented clouds refines it. Solids of revolution
   (dishes) have no visible yaw, so theirs comes from the tracks where they span the move and is otherwise
   left at zero; errors are measured modulo that symmetry (`rigid.transform_error`).
5. A transition per movement (cloud before, cloud after, moved object, transform) with its quality; those
   below the bar (ICP fitness, residual) or overlapping another object's movement are dropped and counted.

Model-deviation samples come from the robot's log instead (`deviation_samples`): for every move the robot
was commanded, the cloud before it, the commanded transform, and the cloud observed once the arm is back at
rest; the label compares the commanded prediction with what happened (`mde.deviation_label`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from spot_maniskill import se3
from spot_maniskill.cloud import SegmentedCloud
from spot_maniskill.learning.data import Transition
from spot_maniskill.observation import CloudConfig, segmented_cloud, voxel_subsample
from spot_maniskill.symmetry import symmetry_order, yaw_period
from spot_maniskill.video.periods import Movement, PeriodConfig, movements
from spot_maniskill.video.rig import CommandedMove, Rig, RigError, lift_depth_image, lift_pixels, sample_depth
from spot_maniskill.video.rigid import fit_quality, icp_refine, icp_yaw, ransac_rigid
from spot_maniskill.video.tracking import TrackConfig, Tracks, track_object


@dataclass(frozen=True)
class ExtractConfig:
    tracks: TrackConfig = field(default_factory=TrackConfig)
    periods: PeriodConfig = field(default_factory=PeriodConfig)
    min_displacement: float = 0.01
    """m: a movement whose transform shifts the object's centre less than this (and turns it less than
    ``min_rotation_deg``) is not a move."""
    min_rotation_deg: float = 10.0
    static_depth_fraction: float = 0.9
    """A movement whose object pixels, in the mask at both its ends (any camera), keep their depth within
    ``static_depth_tolerance_mm`` in at least this fraction is not a move. A rigid move of a centimetre
    changes the depth of most of them (at most 38 % unchanged over the recorded moves, a plate sliding
    on its flat face); a resting object partly hidden by the arm keeps all of them."""
    max_support_gap: float = 0.03
    """m: an object whose lowest visible point is this far above everything under it (the table top, other
    objects' points in its footprint) is held, not at rest: the arm paused while carrying it, and its
    movement goes on into the next one."""
    gripper_links: tuple[str, ...] = ("finger", "hand")
    """Robot links (a substring of their names in the labels) that count as the demonstrator's gripper."""
    touch_pixels: int = 5
    """Gripper pixels bordering the object's mask (within ``touch_radius_px``) and within ``touch_depth``
    of its depth there, in some camera, for the gripper to touch it."""
    touch_radius_px: int = 3
    touch_depth: float = 0.03
    touch_fraction: float = 0.8
    """Fraction of a rest's frames in which the gripper must touch an object (`gripper_touches`) for it to
    be held through the rest at any height: a cup lifted out of a bowl hangs only 2-3 cm above the bowl's
    rim when the arm pauses between its lift and its transit, and a grasp that nudged a cup as it closed
    holds it on the table for 2 s before the lift. After a place the gripper lets go and leaves."""
    static_depth_tolerance_mm: float = 2.0
    min_static_pixels: int = 10
    """Fewer pixels in the mask at both ends than this: no verdict from depth."""
    ransac_threshold: float = 0.006
    min_correspondences: int = 6
    yaw_step_deg: float = 15.0
    """Without track correspondences, ICP starts from the centroid shift at yaws this far apart
    (`start_rotations`)."""
    cube_fitness_margin: float = 0.1
    """Cubes: ICP fits within this fitness of the best count as equally good (`estimate_transform`)."""
    icp_distances: tuple[float, ...] = (0.02, 0.01, 0.005)
    refine_margin: float = 0.03
    """ICP from the tracks' fit is redone without its coarsest stage when it ends with a fitness lower than
    the tracks' fit by more than this (at the finest distance), and the tracks' fit kept when that is
    lower by more than this too."""
    icp_voxel: float = 0.004
    min_fitness: float = 0.5
    """Quality bar: fraction of the object's points before the move that land within the finest ICP
    distance of its points after it."""
    max_rmse: float = 0.004
    cloud: CloudConfig = field(default_factory=CloudConfig)
    seed: int = 0


@dataclass
class Episode:
    """The files of one recorded episode, loaded."""

    folder: Path
    rig: Rig
    gray: dict[str, list[np.ndarray]]
    depth: dict[str, np.ndarray]
    segmentation: dict[str, np.ndarray]
    objects: dict[int, str]
    """Object id -> class, from the labels."""
    segment_to_id: dict[int, int]
    """Segment id -> object id (>= 0) or support id (< 0)."""
    meta: dict
    frame_step: int = 1
    robot_links: dict[int, str] = field(default_factory=dict)
    """Segment id -> robot link name, from the labels (the demonstrator's arm and gripper)."""
    """Every ``frame_step``-th recorded frame was kept: recorded frame f is frame f // frame_step here."""
    _segments_of: dict[int, list[int]] = field(default_factory=dict, repr=False)
    _points: dict[tuple[int, int], np.ndarray] = field(default_factory=dict, repr=False)
    _clouds: dict[tuple[int, CloudConfig], SegmentedCloud] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        for sid, oid in self.segment_to_id.items():
            self._segments_of.setdefault(oid, []).append(sid)

    @property
    def n_frames(self) -> int:
        return len(next(iter(self.gray.values())))

    def mask(self, uid: str, frame: int, object_id: int) -> np.ndarray:
        return np.isin(self.segmentation[uid][frame], self._segments_of.get(object_id, []))

    def object_points(self, frame: int, object_id: int) -> np.ndarray:
        """The object's points at ``frame``, fused over the cameras (world, m; computed once)."""
        key = (frame, object_id)
        if key not in self._points:
            pts = [
                lift_depth_image(self.depth[c.uid][frame], c, self.mask(c.uid, frame, object_id))[0]
                for c in self.rig.cameras
            ]
            self._points[key] = np.concatenate(pts) if pts else np.zeros((0, 3))
        return self._points[key]

    def cloud(self, frame: int, config: CloudConfig | None = None) -> SegmentedCloud:
        """The planner's segmented cloud of ``frame`` (objects and supports, fused over the cameras;
        computed once per frame and config)."""
        config = config or CloudConfig()
        if (frame, config) in self._clouds:
            return self._clouds[(frame, config)]
        xyz, ids = [], []
        for c in self.rig.cameras:
            seg = self.segmentation[c.uid][frame].astype(np.int64)
            known = np.isin(seg, list(self.segment_to_id))
            pts, uv = lift_depth_image(self.depth[c.uid][frame], c, known)
            xyz.append(pts)
            lut = np.vectorize(self.segment_to_id.get)(seg[uv[:, 1].astype(int), uv[:, 0].astype(int)])
            ids.append(np.asarray(lut, np.int64).reshape(-1))
        cloud = segmented_cloud(np.concatenate(xyz), np.concatenate(ids), dict(self.objects), config)
        self._clouds[(frame, config)] = cloud
        return cloud


def _read_video(path: Path) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY))
    cap.release()
    return frames


def _load_array(path: Path, key: str) -> np.ndarray:
    if not path.is_file():
        raise RigError(f"{path}: missing")
    try:
        with np.load(path) as f:
            return f[key]
    except (KeyError, ValueError, OSError) as e:
        raise RigError(f"{path}: no {key!r} array ({e})") from None


def read_labels(folder: Path) -> tuple[dict[int, str], dict[int, int], dict]:
    """The episode's ``labels.json``: object id -> class, segment id -> object id (>= 0) or support id
    (< 0), and the recording's meta."""
    labels_path = Path(folder) / "labels.json"
    if not labels_path.is_file():
        raise RigError(f"{labels_path}: missing (the segment labels)")
    labels = json.loads(labels_path.read_text())
    objects, segment_to_id = {}, {}
    for sid, lab in labels["segments"].items():
        if "object" in lab:
            objects[int(lab["object"])] = lab["class"]
            segment_to_id[int(sid)] = int(lab["object"])
        elif lab.get("support") == "table":
            segment_to_id[int(sid)] = -1
    return objects, segment_to_id, labels.get("meta", {})


def read_robot_links(folder: Path) -> dict[int, str]:
    """Segment id -> robot link name, from the episode's ``labels.json``."""
    labels = json.loads((Path(folder) / "labels.json").read_text())
    return {int(sid): lab["robot"] for sid, lab in labels["segments"].items() if "robot" in lab}


def load_episode(folder: Path, frame_step: int = 1) -> Episode:
    """Read an episode folder; `RigError` naming the file for anything missing or inconsistent. With
    ``frame_step`` > 1 only every ``frame_step``-th frame is kept: the same recording at a lower frame rate."""
    folder = Path(folder)
    rig = Rig.load(folder)
    labels_path = folder / "labels.json"
    objects, segment_to_id, meta = read_labels(folder)
    gray, depth, segmentation = {}, {}, {}
    n = None
    for c in rig.cameras:
        video = folder / f"{c.uid}.mp4"
        if not video.is_file():
            raise RigError(f"{video}: missing")
        gray[c.uid] = _read_video(video)
        depth[c.uid] = _load_array(folder / f"{c.uid}_depth.npz", "depth")
        segmentation[c.uid] = _load_array(folder / f"{c.uid}_segmentation.npz", "segmentation")
        for name, count in (
            (video, len(gray[c.uid])),
            (folder / f"{c.uid}_depth.npz", len(depth[c.uid])),
            (folder / f"{c.uid}_segmentation.npz", len(segmentation[c.uid])),
        ):
            n = count if n is None else n
            if count != n:
                raise RigError(f"{name}: {count} frames, but the episode's other streams have {n}")
        if depth[c.uid].shape[1:] != (c.height, c.width):
            raise RigError(
                f"{folder / f'{c.uid}_depth.npz'}: frames {depth[c.uid].shape[1:]}, calibration says {(c.height, c.width)}"
            )
    if frame_step > 1:
        for c in rig.cameras:
            gray[c.uid] = gray[c.uid][::frame_step]
            depth[c.uid] = depth[c.uid][::frame_step]
            segmentation[c.uid] = segmentation[c.uid][::frame_step]
        rig = Rig(rig.cameras, rig.fps / frame_step)
    ep = Episode(
        folder,
        rig,
        gray,
        depth,
        segmentation,
        objects,
        segment_to_id,
        meta,
        frame_step,
        read_robot_links(folder),
    )
    for oid, cls in sorted(objects.items()):
        sids = [s for s, o in segment_to_id.items() if o == oid]
        if not any(np.isin(segmentation[c.uid], sids).any() for c in rig.cameras):
            raise RigError(f"{labels_path}: object {oid} ({cls}) is never visible in any camera")
    return ep


def track_episode(ep: Episode, config: TrackConfig) -> dict[int, dict[str, Tracks]]:
    """Tracks of every object in every camera."""
    out: dict[int, dict[str, Tracks]] = {}
    for oid in sorted(ep.objects):
        out[oid] = {}
        for c in ep.rig.cameras:
            masks = np.stack([ep.mask(c.uid, t, oid) for t in range(ep.n_frames)])
            out[oid][c.uid] = track_object(ep.gray[c.uid], masks, config)
    return out


def _track_points(ep: Episode, uid: str, tracks: Tracks, frame: int, idx: np.ndarray, oid: int):
    """3D points of tracks ``idx`` at ``frame`` and whether each landed on the object (depth and mask)."""
    cam = next(c for c in ep.rig.cameras if c.uid == uid)
    uv = tracks.uv[idx, frame].astype(np.float64)
    z = sample_depth(ep.depth[uid][frame], uv)
    rc = np.clip(np.rint(uv).astype(int), 0, [cam.width - 1, cam.height - 1])
    on = (z > 0) & ep.mask(uid, frame, oid)[rc[:, 1], rc[:, 0]]
    return lift_pixels(uv, z, cam), on


def object_speed(ep: Episode, oid: int, tracks: dict[str, Tracks]) -> np.ndarray:
    """(T,) m/s: the median 3D displacement of the object's tracks from the previous frame (NaN: none)."""
    speed = np.full(ep.n_frames, np.nan)
    for t in range(1, ep.n_frames):
        d = []
        for uid, tr in tracks.items():
            idx = np.flatnonzero(tr.alive(t - 1) & tr.alive(t))
            if len(idx) == 0:
                continue
            p0, ok0 = _track_points(ep, uid, tr, t - 1, idx, oid)
            p1, ok1 = _track_points(ep, uid, tr, t, idx, oid)
            ok = ok0 & ok1
            d.append(np.linalg.norm(p1[ok] - p0[ok], axis=1))
        d = np.concatenate(d) if d else np.zeros(0)
        if len(d):
            speed[t] = float(np.median(d)) * ep.rig.fps
    return speed


@dataclass
class ExtractedMove:
    object_id: int
    object_class: str
    movement: Movement
    transform: np.ndarray
    quality: dict
    dropped: str | None = None
    """Why the transition is not in the dataset (None: kept)."""

    def to_json(self) -> dict:
        return {
            "object": self.object_id,
            "class": self.object_class,
            "before": self.movement.before,
            "after": self.movement.after,
            "transform": np.asarray(self.transform).tolist(),
            "quality": self.quality,
            "dropped": self.dropped,
        }


def estimate_transform(
    ep: Episode, oid: int, mv: Movement, tracks: dict[str, Tracks], config: ExtractConfig
) -> tuple[np.ndarray, dict]:
    """World-frame transform of object ``oid`` over movement ``mv``, and how it was found."""
    a, b = [], []
    for uid, tr in tracks.items():
        idx = tr.spanning(mv.before, mv.after)
        if len(idx) == 0:
            continue
        p0, ok0 = _track_points(ep, uid, tr, mv.before, idx, oid)
        p1, ok1 = _track_points(ep, uid, tr, mv.after, idx, oid)
        a.append(p0[ok0 & ok1])
        b.append(p1[ok0 & ok1])
    a = np.concatenate(a) if a else np.zeros((0, 3))
    b = np.concatenate(b) if b else np.zeros((0, 3))
    src, dst = ep.object_points(mv.before, oid), ep.object_points(mv.after, oid)
    quality: dict = {"correspondences": len(a), "points_before": len(src), "points_after": len(dst)}
    rng = np.random.default_rng(config.seed)
    init = None
    if len(a) >= config.min_correspondences:
        r = ransac_rigid(a, b, config.ransac_threshold, rng, min_inliers=config.min_correspondences)
        if r is not None:
            init = r.transform
            quality.update(init="tracks", inliers=int(r.inliers.sum()), ransac_rmse=r.rmse)
    if init is None:
        if len(src) == 0 or len(dst) == 0:
            quality.update(init="none")
            return np.eye(4), quality
        quality.update(init="centroid", inliers=0)
    s = src[voxel_subsample(src, config.icp_voxel)]
    d = dst[voxel_subsample(dst, config.icp_voxel)]
    if init is not None:
        icp = icp_refine(s, d, init, config.icp_distances)
        start = fit_quality(s, d, init, config.icp_distances[-1])
        if start.fitness > icp.fitness + config.refine_margin and len(config.icp_distances) > 1:
            # the coarsest stage slid a good track fit along a face of a partial view: refine it with
            # the finer stages alone, and keep the tracks' own fit if that fits worse too
            fine = icp_refine(s, d, init, config.icp_distances[1:])
            icp = fine if fine.fitness >= start.fitness - config.refine_margin else start
    else:  # the centroid shift, from each of `start_rotations`
        c0, c1 = src.mean(0), dst.mean(0)
        tries = []
        for R in start_rotations(ep.objects[oid], config.yaw_step_deg):
            start = se3.make_transform(R, c1 - R @ c0)
            tries.append(icp_refine(s, d, start, config.icp_distances))
        # and from no motion at all: uncovering an object's top (the block on it was taken away) shifts
        # its visible centroid, and tracks at its edge can be dragged along by the block moving past
        tries.append(icp_refine(s, d, np.eye(4), config.icp_distances))
        icp = max(tries, key=lambda r: (round(r.fitness, 2), -r.rmse))
        if symmetry_order(ep.objects[oid]) == 4:
            # a cube fits itself turned 90 deg about any axis, and partial views can make a tipped fit
            # the better one: take the least tilted of the fits nearly as good as the best, upright ones
            # (turned about the vertical only) among them
            for R in start_rotations(ep.objects[oid], config.yaw_step_deg):
                tries.append(icp_yaw(s, d, se3.make_transform(R, c1 - R @ c0), config.icp_distances))
            close = [r for r in tries if r.fitness >= icp.fitness - config.cube_fitness_margin]
            icp = min(close, key=lambda r: (round(_tilt_deg(r.transform) / 10), -r.fitness, r.rmse))
    quality.update(icp_fitness=icp.fitness, icp_rmse=icp.rmse)
    return icp.transform, quality


def _tilt_deg(T: np.ndarray) -> float:
    """Angle (deg) between the world's vertical and where T turns it."""
    return float(np.rad2deg(np.arccos(np.clip(T[2, 2], -1.0, 1.0))))


def start_rotations(object_class: str, yaw_step_deg: float) -> list[np.ndarray]:
    """The rotations ICP starts from without track correspondences: yaws every ``yaw_step_deg`` over the
    class's yaw period; for a solid of revolution, whose yaw cannot be seen, upright and tipped over
    instead (90 deg about eight horizontal axes, and upside down): a cup knocked onto its side."""
    order = symmetry_order(object_class)
    if order != 0:
        return [se3.rot_z(y) for y in np.arange(0.0, yaw_period(order), np.deg2rad(yaw_step_deg))]
    out = [np.eye(3), se3.rot_y(np.pi)]
    for a in np.arange(0.0, 2 * np.pi, np.pi / 4):
        out.append(se3.rot_z(a) @ se3.rot_y(np.pi / 2) @ se3.rot_z(-a))
    return out


def visible_rotation_deg(T: np.ndarray, object_class: str) -> float:
    """How far T turns the object, in degrees; for a solid of revolution (standing upright) only the tilt
    of its axis, since its yaw cannot be seen."""
    if symmetry_order(object_class) == 0:
        return _tilt_deg(T)
    return float(np.rad2deg(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1.0, 1.0))))


def unchanged_depth_fraction(
    ep: Episode, oid: int, before: int, after: int, tolerance_mm: float
) -> tuple[float, int]:
    """Of the object's pixels in its mask at both frames (every camera), the fraction whose depth changed
    by at most ``tolerance_mm``, and their count."""
    kept = total = 0
    for c in ep.rig.cameras:
        both = ep.mask(c.uid, before, oid) & ep.mask(c.uid, after, oid)
        d0 = ep.depth[c.uid][before][both].astype(np.float64)
        d1 = ep.depth[c.uid][after][both].astype(np.float64)
        kept += int((np.abs(d1 - d0) <= tolerance_mm).sum())
        total += int(both.sum())
    return (kept / total if total else float("nan")), total


def support_gap(ep: Episode, oid: int, frame: int, margin: float = 0.01) -> float:
    """How far (m) the object's lowest visible points lie above what is under them at ``frame``: the table
    top (z = 0) or the highest point of another object within its footprint (grown by ``margin``) and
    below its bottom; 0 for an object without points."""
    pts = ep.object_points(frame, oid)
    if len(pts) < 10:
        return 0.0
    bottom = float(np.percentile(pts[:, 2], 2))
    lo, hi = pts[:, :2].min(0) - margin, pts[:, :2].max(0) + margin
    support = 0.0
    for other in ep.objects:
        if other == oid:
            continue
        q = ep.object_points(frame, other)
        under = np.all((q[:, :2] >= lo) & (q[:, :2] <= hi), axis=1) & (q[:, 2] < bottom + margin)
        if under.any():
            support = max(support, float(q[under, 2].max()))
    return max(0.0, bottom - support)


def gripper_touches(ep: Episode, oid: int, frame: int, config: ExtractConfig) -> bool:
    """Whether the gripper's pixels (``gripper_links``) border the object's mask at ``frame`` at about its
    depth (``touch_pixels``, ``touch_radius_px``, ``touch_depth``) in some camera."""
    ids = [s for s, name in ep.robot_links.items() if any(k in name for k in config.gripper_links)]
    if not ids:
        return False
    r = config.touch_radius_px
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    for c in ep.rig.cameras:
        obj = ep.mask(c.uid, frame, oid)
        if not obj.any():
            continue
        depth = ep.depth[c.uid][frame].astype(np.float64) / 1000.0
        near_obj = cv2.dilate(obj.astype(np.uint8), kernel).astype(bool)
        grip = np.isin(ep.segmentation[c.uid][frame], ids) & near_obj & (depth > 0)
        if grip.sum() < config.touch_pixels:
            continue
        obj_there = obj & cv2.dilate(grip.astype(np.uint8), kernel).astype(bool) & (depth > 0)
        if obj_there.any() and abs(np.median(depth[grip]) - np.median(depth[obj_there])) < config.touch_depth:
            return True
    return False


def held(ep: Episode, oid: int, rest: tuple[int, int], config: ExtractConfig) -> bool:
    """Whether the object is in the demonstrator's gripper rather than at rest over the frames ``rest``
    (first, last): hanging in the air at the first (`support_gap` above ``max_support_gap``), or with the
    gripper against it through the rest (``touch_fraction`` of its frames; after a place the gripper lets
    go and leaves, and before a retried grasp it goes back to its observation pose)."""
    first, last = rest
    if support_gap(ep, oid, first) > config.max_support_gap:
        return True
    frames = range(first, max(first, last) + 1)
    allowed_misses = int((1.0 - config.touch_fraction) * len(frames))
    misses = 0
    for f in frames:
        if not gripper_touches(ep, oid, f, config):
            misses += 1
            if misses > allowed_misses:
                return False
    return True


def supported_movements(
    ep: Episode, oid: int, found: list[Movement], config: ExtractConfig
) -> list[Movement]:
    """``found`` with every rest in which the object is `held` (from the frame that ends a movement to the
    one that starts the next, or the episode's end) joined to the movement after it; a movement ending so
    at the end of the episode is left out."""
    out: list[Movement] = []
    for i, mv in enumerate(found):
        if i > 0 and held(ep, oid, (found[i - 1].after, mv.before), config):
            out[-1] = Movement(out[-1].before, mv.after)
        else:
            out.append(mv)
    if found and held(ep, oid, (found[-1].after, ep.n_frames - 1), config):
        out.pop()
    return out


def _centroid_shift(ep: Episode, oid: int, mv: Movement) -> float:
    p0, p1 = ep.object_points(mv.before, oid), ep.object_points(mv.after, oid)
    if len(p0) == 0 or len(p1) == 0:
        return float("inf")
    return float(np.linalg.norm(p1.mean(0) - p0.mean(0)))


@dataclass
class Analysis:
    """What the extraction found in an episode: tracks and speed per object, and the moves."""

    tracks: dict[int, dict[str, Tracks]]
    speed: dict[int, np.ndarray]
    moves: list[ExtractedMove]


def analyse_episode(ep: Episode, config: ExtractConfig | None = None) -> Analysis:
    """Track every object, find its movements, and estimate and judge each movement's transform."""
    config = config or ExtractConfig()
    tracks = track_episode(ep, config.tracks)
    speeds: dict[int, np.ndarray] = {}
    found: list[ExtractedMove] = []
    for oid in sorted(ep.objects):
        speeds[oid] = speed = object_speed(ep, oid, tracks[oid])
        found_here = movements(speed, ep.rig.fps, config.periods)
        for mv in supported_movements(ep, oid, found_here, config):
            still, n = unchanged_depth_fraction(
                ep, oid, mv.before, mv.after, config.static_depth_tolerance_mm
            )
            if n >= config.min_static_pixels and still >= config.static_depth_fraction:
                continue
            T, quality = estimate_transform(ep, oid, mv, tracks[oid], config)
            pts = ep.object_points(mv.before, oid)
            centre = pts.mean(0) if len(pts) else np.zeros(3)
            shift = float(np.linalg.norm(se3.apply(T, centre[None])[0] - centre)) if len(pts) else np.inf
            turn = visible_rotation_deg(T, ep.objects[oid])
            quality.update(shift=shift, centroid_shift=_centroid_shift(ep, oid, mv), rotation_deg=turn)
            if shift < config.min_displacement and turn < config.min_rotation_deg:
                continue
            found.append(ExtractedMove(oid, ep.objects[oid], mv, T, quality))
    found.sort(key=lambda m: (m.movement.before, m.object_id))
    for m in found:
        q = m.quality
        if q.get("init") == "none":
            m.dropped = "no_points"
        elif any(
            o is not m and o.movement.before < m.movement.after and m.movement.before < o.movement.after
            for o in found
        ):
            m.dropped = "concurrent"
        elif q["icp_fitness"] < config.min_fitness or q["icp_rmse"] > config.max_rmse:
            m.dropped = "quality"
    return Analysis(tracks, speeds, found)


def extract_moves(ep: Episode, config: ExtractConfig | None = None) -> list[ExtractedMove]:
    """Every move in the episode, in the order they started, with transforms and quality."""
    return analyse_episode(ep, config).moves


def transitions(
    ep: Episode, moves: list[ExtractedMove], config: ExtractConfig | None = None
) -> list[Transition]:
    """The dataset's transitions of the kept moves (cloud before, cloud after, object, transform)."""
    config = config or ExtractConfig()
    env_id, seed = ep.meta.get("env_id", "?"), int(ep.meta.get("seed", 0))
    out = []
    for m in (m for m in moves if m.dropped is None):
        before, after = ep.cloud(m.movement.before, config.cloud), ep.cloud(m.movement.after, config.cloud)
        out.append(Transition(before, after, m.object_id, m.transform, env_id, seed, index=len(out)))
    return out


def deviation_samples(ep: Episode, log: list[CommandedMove], config: ExtractConfig | None = None):
    """A model-deviation sample per commanded move of the robot's log: the cloud of the last frame before
    the move, the commanded transform, and the cloud of its last frame (the arm at rest again), labelled by
    `mde.deviation_label` with the task's eps. Failed and off-target moves are kept: they are the
    deviations the estimator learns."""
    from spot_maniskill.learning.mde import labelled_sample, mde_labels_for

    config = config or ExtractConfig()
    env_id, seed = ep.meta.get("env_id", "?"), int(ep.meta.get("seed", 0))
    eps = mde_labels_for(env_id).eps
    out = []
    for move in log:
        f0 = max(move.first - 1, 0) // ep.frame_step
        f1 = min(move.last // ep.frame_step, ep.n_frames - 1)
        start, executed = ep.cloud(f0, config.cloud), ep.cloud(f1, config.cloud)
        if move.object_id not in start.movable_ids:
            continue  # hidden from every camera before the move: nothing to predict
        out.append(labelled_sample(start, executed, move.object_id, move.transform, eps, env_id, seed))
    return out


__all__ = [
    "Episode",
    "deviation_samples",
    "ExtractConfig",
    "ExtractedMove",
    "estimate_transform",
    "extract_moves",
    "load_episode",
    "transitions",
]
