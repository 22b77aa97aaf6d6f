"""SE(3) helpers: the project's one place for 4x4 transforms, quaternions (wxyz) and yaw.

All functions take numpy arrays and broadcast over leading batch dimensions where that is natural.
Quaternions are (w, x, y, z) as in SAPIEN / ManiSkill; a 7-D pose is (x, y, z, qw, qx, qy, qz).
"""

from __future__ import annotations

import numpy as np


def identity(batch: tuple[int, ...] = ()) -> np.ndarray:
    """Identity transform(s) of shape batch + (4, 4)."""
    return np.broadcast_to(np.eye(4), (*batch, 4, 4)).copy()


def make_transform(rotation: np.ndarray | None = None, translation: np.ndarray | None = None) -> np.ndarray:
    """Build (..., 4, 4) from a (..., 3, 3) rotation and a (..., 3) translation."""
    rotation = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    translation = np.zeros(3) if translation is None else np.asarray(translation, dtype=np.float64)
    batch = np.broadcast_shapes(rotation.shape[:-2], translation.shape[:-1])
    T = identity(batch)
    T[..., :3, :3] = rotation
    T[..., :3, 3] = translation
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transform(s) (..., 4, 4)."""
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return make_transform(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply (..., 4, 4) to points (..., N, 3); float32 in, float32 out."""
    T = np.asarray(T)
    out = np.einsum("...ij,...nj->...ni", T[..., :3, :3], points) + T[..., None, :3, 3]
    return out.astype(points.dtype, copy=False)


def rot_z(yaw: np.ndarray | float) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about the world z axis."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros((*yaw.shape, 3, 3))
    R[..., 0, 0], R[..., 0, 1] = c, -s
    R[..., 1, 0], R[..., 1, 1] = s, c
    R[..., 2, 2] = 1.0
    return R


def rot_x(angle: np.ndarray | float) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about the x axis (e.g. a gripper's ortho axis, in its own frame)."""
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros((*angle.shape, 3, 3))
    R[..., 1, 1], R[..., 1, 2] = c, -s
    R[..., 2, 1], R[..., 2, 2] = s, c
    R[..., 0, 0] = 1.0
    return R


def rot_y(angle: np.ndarray | float) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about the y axis (e.g. a gripper's closing axis, in its own frame)."""
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros((*angle.shape, 3, 3))
    R[..., 0, 0], R[..., 0, 2] = c, s
    R[..., 2, 0], R[..., 2, 2] = -s, c
    R[..., 1, 1] = 1.0
    return R


def yaw_about(
    center: np.ndarray, yaw: np.ndarray | float, translation: np.ndarray | None = None
) -> np.ndarray:
    """World-frame transform that rotates by ``yaw`` about the vertical axis through ``center``,
    then translates by ``translation``: p -> R (p - c) + c + t."""
    center = np.asarray(center, dtype=np.float64)
    R = rot_z(yaw)
    t = np.zeros(3) if translation is None else np.asarray(translation, dtype=np.float64)
    offset = center - np.einsum("...ij,...j->...i", R, center) + t
    return make_transform(R, offset)


def yaw_of(T: np.ndarray) -> np.ndarray:
    """Yaw (rotation about world z) of transform(s) or rotation matrices."""
    return np.arctan2(T[..., 1, 0], T[..., 0, 0])


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) wxyz quaternions to (..., 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.empty((*q.shape[:-1], 3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices to (..., 4) wxyz quaternions with w >= 0."""
    R = np.asarray(R, dtype=np.float64)
    batch = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    q = np.empty((R.shape[0], 4))
    for i, m in enumerate(R):
        tr = np.trace(m)
        if tr > 0:
            s = 2.0 * np.sqrt(tr + 1.0)
            q[i] = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
            q[i] = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
        elif m[1, 1] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
            q[i] = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
            q[i] = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q.reshape(*batch, 4)


def yaw_quat(yaw: np.ndarray | float) -> np.ndarray:
    """wxyz quaternion(s) of a rotation about world z."""
    yaw = np.asarray(yaw, dtype=np.float64)
    return np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], axis=-1)


def pose_to_matrix(pose: np.ndarray) -> np.ndarray:
    """(..., 7) poses (xyz + wxyz) to (..., 4, 4)."""
    pose = np.asarray(pose, dtype=np.float64)
    return make_transform(quat_to_matrix(pose[..., 3:]), pose[..., :3])


def matrix_to_pose(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) to (..., 7) poses (xyz + wxyz)."""
    T = np.asarray(T, dtype=np.float64)
    return np.concatenate([T[..., :3, 3], matrix_to_quat(T[..., :3, :3])], axis=-1)


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Geodesic angle (radians) of rotation matrices (..., 3, 3)."""
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))
