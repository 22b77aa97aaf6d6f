"""Rigid transforms between two 3D point sets: SVD (Kabsch), RANSAC over correspondences, ICP refinement
(open3d's registration), and the error between two transforms of a symmetric object."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spot_maniskill import se3
from spot_maniskill.symmetry import symmetry_order


def kabsch(a: np.ndarray, b: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """The 4x4 rigid transform T minimising sum |T a_i - b_i|^2 (a, b: (N, 3), N >= 3)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    w = np.ones(len(a)) if weights is None else np.asarray(weights, np.float64)
    w = w / w.sum()
    ca, cb = w @ a, w @ b
    H = (a - ca).T @ ((b - cb) * w[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return se3.make_transform(R, cb - R @ ca)


@dataclass(frozen=True)
class RansacResult:
    transform: np.ndarray
    inliers: np.ndarray
    """Boolean mask over the correspondences."""
    rmse: float
    """Root-mean-square residual of the inliers (m)."""


def ransac_rigid(
    a: np.ndarray,
    b: np.ndarray,
    threshold: float,
    rng: np.random.Generator,
    iterations: int = 200,
    min_inliers: int = 4,
) -> RansacResult | None:
    """RANSAC over 3-point samples of the correspondences a_i -> b_i, refit by SVD on the inliers; None when
    fewer than ``min_inliers`` agree."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    n = len(a)
    if n < max(3, min_inliers):
        return None
    best = np.zeros(n, bool)
    for _ in range(iterations):
        idx = rng.choice(n, 3, replace=False)
        if np.linalg.matrix_rank(a[idx] - a[idx].mean(0), tol=1e-4) < 2:
            continue
        T = kabsch(a[idx], b[idx])
        inl = np.linalg.norm(se3.apply(T, a) - b, axis=1) < threshold
        if inl.sum() > best.sum():
            best = inl
    if best.sum() < min_inliers:
        return None
    for _ in range(3):  # refit on the inliers, then re-select them
        T = kabsch(a[best], b[best])
        res = np.linalg.norm(se3.apply(T, a) - b, axis=1)
        new = res < threshold
        if new.sum() < min_inliers or np.array_equal(new, best):
            break
        best = new
    rmse = float(np.sqrt(np.mean(res[best] ** 2)))
    return RansacResult(T, best, rmse)


@dataclass(frozen=True)
class IcpResult:
    transform: np.ndarray
    fitness: float
    """Fraction of source points with a target point within the correspondence distance."""
    rmse: float


def fit_quality(source: np.ndarray, target: np.ndarray, T: np.ndarray, distance: float) -> IcpResult:
    """``T``'s fit of ``source`` onto ``target`` as ICP scores it: the fraction of transformed source points
    with a target point within ``distance`` (m), and their residual."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(np.asarray(target, np.float64)).query(se3.apply(T, np.asarray(source, np.float64)))
    near = d < distance
    return IcpResult(
        np.asarray(T, np.float64),
        float(near.mean()),
        float(np.sqrt(np.mean(d[near] ** 2))) if near.any() else 0.0,
    )


def icp_refine(
    source: np.ndarray,
    target: np.ndarray,
    init: np.ndarray,
    distances: tuple[float, ...] = (0.02, 0.01, 0.005),
    iterations: int = 60,
    normal_radius: float = 0.01,
) -> IcpResult:
    """Point-to-plane ICP (open3d) of ``source`` onto ``target`` from ``init``, coarse to fine over the
    correspondence ``distances`` (m); fitness and residual are those of the finest. Point-to-plane lets
    partial views of the same surface slide along it, where point-to-point pulls them together and tilts
    the object by a few degrees."""
    import open3d as o3d

    def cloud(p):
        pc = o3d.geometry.PointCloud()
        pc.points = o3d.utility.Vector3dVector(np.asarray(p, np.float64))
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=normal_radius, max_nn=30))
        return pc

    reg = o3d.pipelines.registration
    src, dst = cloud(source), cloud(target)
    T = np.asarray(init, np.float64)
    for d in distances:
        result = reg.registration_icp(
            src,
            dst,
            d,
            T,
            reg.TransformationEstimationPointToPlane(),
            reg.ICPConvergenceCriteria(max_iteration=iterations),
        )
        T = np.array(result.transformation)
    return IcpResult(T, float(result.fitness), float(result.inlier_rmse))


def icp_yaw(
    source: np.ndarray,
    target: np.ndarray,
    init: np.ndarray,
    distances: tuple[float, ...] = (0.02, 0.01, 0.005),
    iterations: int = 30,
) -> IcpResult:
    """ICP restricted to a turn about the vertical and a translation (for an object that stays upright),
    from ``init`` (whose own rotation is kept), coarse to fine over the correspondence ``distances``."""
    from scipy.spatial import cKDTree

    source, target = np.asarray(source, np.float64), np.asarray(target, np.float64)
    tree = cKDTree(target)
    T = np.asarray(init, np.float64).copy()
    for d in distances:
        for _ in range(iterations):
            moved = se3.apply(T, source)
            dist, idx = tree.query(moved, distance_upper_bound=d)
            ok = np.isfinite(dist)
            if ok.sum() < 3:
                break
            a, b = moved[ok], target[idx[ok]]
            ca, cb = a.mean(0), b.mean(0)
            H = (a[:, :2] - ca[:2]).T @ (b[:, :2] - cb[:2])
            yaw = np.arctan2(H[0, 1] - H[1, 0], H[0, 0] + H[1, 1])
            step = se3.yaw_about(ca, yaw, cb - ca)
            T = step @ T
            if abs(yaw) < 1e-6 and np.linalg.norm(cb - ca) < 1e-6:
                break
    return fit_quality(source, target, T, distances[-1])


def transform_error(
    estimate: np.ndarray, truth: np.ndarray, object_pose: np.ndarray, object_class: str
) -> tuple[float, float]:
    """(translation m, rotation deg) between two world-frame transforms of an object at ``object_pose``
    (4x4, before the move): the distance between where each puts the object's centre, and the angle
    between where each puts its frame, folded by the class's symmetry about its vertical axis (`symmetry`:
    for solids of revolution only the tilt of the axis counts)."""
    a, b = estimate @ object_pose, truth @ object_pose
    dt = float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
    D = b[:3, :3].T @ a[:3, :3]  # estimate relative to truth, in the object's frame
    order = symmetry_order(object_class)
    if order == 0:
        angle = np.arccos(np.clip(D[2, 2], -1.0, 1.0))
    else:
        angle = min(
            np.arccos(np.clip((np.trace(D @ se3.rot_z(2 * np.pi * k / order)) - 1) / 2, -1.0, 1.0))
            for k in range(order)
        )
    return dt, float(np.rad2deg(angle))
