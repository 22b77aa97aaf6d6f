"""A synthetic recorded episode without the simulator: one textured cube on a textured table, ray cast
into an oblique camera while it rests, moves by a known transform (lifted on an arc), and rests again."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from spot_maniskill import se3
from spot_maniskill.video.rig import CameraCalibration, CommandedMove, Rig, save_robot_log

SIZE = 0.06
W = H = 160
CUBE_SEGMENT, TABLE_SEGMENT = 5, 2


def camera() -> CameraCalibration:
    eye, target = np.array([0.22, 0.16, 0.28]), np.array([0.0, 0.0, 0.0])
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    cam_to_world = se3.make_transform(np.stack([x, y, z], axis=1), eye)
    f = 0.5 * W / np.tan(np.deg2rad(25.0))
    K = np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1.0]])
    return CameraCalibration("cam", W, H, K, np.linalg.inv(cam_to_world))


def _pattern(p: np.ndarray, cell: float, seed: int) -> np.ndarray:
    """A random grey per ``cell``-sized voxel of the points (printed speckle texture)."""
    k = np.floor(p / cell).astype(np.int64)
    h = (k[:, 0] * 73856093) ^ (k[:, 1] * 19349663) ^ (k[:, 2] * 83492791) ^ seed
    return (40 + (np.abs(h) % 200)).astype(np.uint8)


def render(cam: CameraCalibration, pose: np.ndarray):
    """RGB (H, W, 3), depth (mm), segmentation of the cube at ``pose`` (4x4, centre) on the table z = 0."""
    v, u = np.mgrid[0:H, 0:W]
    rays = np.stack(
        [
            (u + 0.5 - cam.K[0, 2]) / cam.K[0, 0],
            (v + 0.5 - cam.K[1, 2]) / cam.K[1, 1],
            np.ones_like(u, float),
        ],
        -1,
    )
    c2w = cam.camera_to_world
    d_world = rays.reshape(-1, 3) @ c2w[:3, :3].T
    o = c2w[:3, 3]
    t_table = np.where(d_world[:, 2] < 0, -o[2] / d_world[:, 2], np.inf)
    inv = se3.invert(pose)
    o_obj = inv[:3, :3] @ o + inv[:3, 3]
    d_obj = d_world @ inv[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-SIZE / 2 - o_obj) / d_obj, (SIZE / 2 - o_obj) / d_obj
    t_near = np.nanmax(np.minimum(t1, t2), axis=1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=1)
    hit_cube = (t_near <= t_far) & (t_near > 0)
    t = np.where(hit_cube & (t_near < t_table), t_near, t_table)
    on_cube = hit_cube & (t_near < t_table)
    p = o + t[:, None] * d_world
    grey = np.zeros(len(p), np.uint8)
    p_obj = p[on_cube] @ inv[:3, :3].T + inv[:3, 3]
    grey[on_cube] = _pattern(p_obj, 0.005, 1)
    grey[~on_cube] = _pattern(p[~on_cube] * [1, 1, 0], 0.02, 2) // 2 + 60
    depth_m = t * (rays.reshape(-1, 3)[:, 2])  # z along the optical axis
    depth = np.clip(np.rint(depth_m * 1000), 0, 65535).astype(np.uint16).reshape(H, W)
    seg = np.where(on_cube, CUBE_SEGMENT, TABLE_SEGMENT).astype(np.uint16).reshape(H, W)
    rgb = np.repeat(grey.reshape(H, W, 1), 3, axis=2)
    rgb[..., 0] = np.where(on_cube.reshape(H, W), np.minimum(255, rgb[..., 0].astype(int) + 50), rgb[..., 0])
    return rgb, depth, seg


def write_episode(folder: Path, T: np.ndarray, rest: int = 14, moving: int = 12, fps: float = 10.0) -> Path:
    """The cube rests at P0, moves to T @ P0 over ``moving`` frames (lifted 4 cm half-way), rests."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cam = camera()
    P0 = se3.make_transform(translation=[-0.03, -0.02, SIZE / 2])
    P1 = T @ P0
    yaw = float(np.arctan2(T[1, 0], T[0, 0]))
    poses = [P0] * rest
    for k in range(1, moving + 1):
        s = k / (moving + 1)
        P = se3.make_transform(
            se3.rot_z(s * yaw), (1 - s) * P0[:3, 3] + s * P1[:3, 3] + [0, 0, 0.04 * np.sin(np.pi * s)]
        )
        poses.append(P)
    poses += [P1] * rest
    video = cv2.VideoWriter(str(folder / "cam.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), fps, (W, H))
    depths, segs = [], []
    for P in poses:
        rgb, depth, seg = render(cam, P)
        video.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        depths.append(depth)
        segs.append(seg)
    video.release()
    np.savez_compressed(folder / "cam_depth.npz", depth=np.stack(depths))
    np.savez_compressed(folder / "cam_segmentation.npz", segmentation=np.stack(segs))
    Rig((cam,), fps).save(folder)
    labels = {
        str(CUBE_SEGMENT): {"object": 0, "class": "red_block"},
        str(TABLE_SEGMENT): {"support": "table"},
    }
    (folder / "labels.json").write_text(
        json.dumps({"segments": labels, "meta": {"env_id": "synthetic", "seed": 0}})
    )
    pose7 = np.stack([se3.matrix_to_pose(P) for P in poses])[:, None]
    save_robot_log(folder, [CommandedMove(0, 0, T, 0, len(poses) - 1, True, "ok")])
    np.savez_compressed(folder / "ground_truth.npz", poses=pose7, times=np.arange(len(poses)) / fps)
    return folder
