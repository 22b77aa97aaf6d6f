"""A recorded camera rig on disk: calibration, frame files, segment labels, and lifting pixels to 3D.

An episode folder holds, per camera ``<uid>``:

    <uid>.mp4                 RGB frames (mp4v), T frames at ``fps``
    <uid>_depth.npz           ``depth`` uint16 (T, H, W), millimetres along the optical axis, 0 = no return
    <uid>_segmentation.npz    ``segmentation`` uint16 (T, H, W), per-pixel segment ids

and, for the rig:

    calibration.json   per camera: width, height, intrinsics K (3x3, OpenCV), world_to_camera (4x4, OpenCV
                       axes: x right, y down, z forward); the frame rate
    labels.json        segment id -> what it is: {"object": id, "class": name}, {"support": "table"}, or
                       {"robot": link}; the stand-in for an open-vocabulary segmenter such as Grounded-SAM
    robot_log.json     the robot's own record of each move it was commanded: the object, the commanded
                       transform (world frame), its first and last frame, and the executor's outcome
    ground_truth.npz   simulator object poses and times per frame: written for evaluation only, never read
                       by the extraction
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

CALIBRATION_FORMAT = "spot-maniskill-rig/1"
ROBOT_LOG_FORMAT = "spot-maniskill-robot-log/1"
ROBOT_LOG = "robot_log.json"


class RigError(ValueError):
    """A recorded episode folder that cannot be read: the message names the file."""


@dataclass(frozen=True)
class CameraCalibration:
    uid: str
    width: int
    height: int
    K: np.ndarray
    """3x3 intrinsics (OpenCV)."""
    world_to_camera: np.ndarray
    """4x4 extrinsics, OpenCV camera axes."""

    @property
    def camera_to_world(self) -> np.ndarray:
        return np.linalg.inv(self.world_to_camera)

    def to_json(self) -> dict:
        return {
            "uid": self.uid,
            "width": self.width,
            "height": self.height,
            "K": np.asarray(self.K).tolist(),
            "world_to_camera": np.asarray(self.world_to_camera).tolist(),
        }

    @classmethod
    def from_json(cls, d: dict) -> CameraCalibration:
        return cls(
            d["uid"], int(d["width"]), int(d["height"]), np.array(d["K"]), np.array(d["world_to_camera"])
        )


@dataclass(frozen=True)
class Rig:
    cameras: tuple[CameraCalibration, ...]
    fps: float

    def save(self, folder: Path) -> Path:
        path = Path(folder) / "calibration.json"
        data = {"format": CALIBRATION_FORMAT, "fps": self.fps, "cameras": [c.to_json() for c in self.cameras]}
        path.write_text(json.dumps(data, indent=1))
        return path

    @classmethod
    def load(cls, folder: Path) -> Rig:
        path = Path(folder) / "calibration.json"
        if not path.is_file():
            raise RigError(f"{path}: no calibration file (camera intrinsics and extrinsics)")
        try:
            data = json.loads(path.read_text())
            if data.get("format") != CALIBRATION_FORMAT:
                raise RigError(f"{path}: format {data.get('format')!r}, expected {CALIBRATION_FORMAT!r}")
            return cls(tuple(CameraCalibration.from_json(c) for c in data["cameras"]), float(data["fps"]))
        except (KeyError, TypeError, ValueError, json.JSONDecodeError) as e:
            if isinstance(e, RigError):
                raise
            raise RigError(f"{path}: not a calibration file ({e})") from None


@dataclass(frozen=True)
class CommandedMove:
    """One move the robot was commanded, from its log: frames ``first`` .. ``last`` of the recording cover
    the move and the rest after it; frame ``first - 1`` is the last one before it started."""

    index: int
    object_id: int
    transform: np.ndarray
    first: int
    last: int
    ok: bool
    reason: str

    def to_json(self) -> dict:
        return {
            "index": self.index,
            "object": self.object_id,
            "commanded_transform": np.asarray(self.transform).tolist(),
            "frames": [self.first, self.last],
            "ok": self.ok,
            "reason": self.reason,
        }


def save_robot_log(folder: Path, moves: list[CommandedMove]) -> Path:
    path = Path(folder) / ROBOT_LOG
    path.write_text(json.dumps({"format": ROBOT_LOG_FORMAT, "moves": [m.to_json() for m in moves]}, indent=1))
    return path


def load_robot_log(folder: Path) -> list[CommandedMove]:
    """The commanded moves of an episode folder; `RigError` naming the file if it is missing or unreadable."""
    path = Path(folder) / ROBOT_LOG
    if not path.is_file():
        raise RigError(f"{path}: missing (the robot's log of its commanded moves)")
    try:
        data = json.loads(path.read_text())
        if data.get("format") != ROBOT_LOG_FORMAT:
            raise RigError(f"{path}: format {data.get('format')!r}, expected {ROBOT_LOG_FORMAT!r}")
        return [
            CommandedMove(
                int(m["index"]),
                int(m["object"]),
                np.array(m["commanded_transform"], dtype=np.float64).reshape(4, 4),
                int(m["frames"][0]),
                int(m["frames"][1]),
                bool(m["ok"]),
                str(m["reason"]),
            )
            for m in data["moves"]
        ]
    except (KeyError, TypeError, ValueError, IndexError, json.JSONDecodeError) as e:
        if isinstance(e, RigError):
            raise
        raise RigError(f"{path}: not a robot log ({e})") from None


def lift_pixels(uv: np.ndarray, depth_m: np.ndarray, camera: CameraCalibration) -> np.ndarray:
    """World points (N, 3) of pixels ``uv`` (N, 2; column, row; sub-pixel allowed) at depths ``depth_m``
    (N,) in metres along the optical axis."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    z = np.asarray(depth_m, dtype=np.float64).reshape(-1)
    K = camera.K
    x = (uv[:, 0] - K[0, 2]) / K[0, 0] * z
    y = (uv[:, 1] - K[1, 2]) / K[1, 1] * z
    cam = np.column_stack([x, y, z])
    T = camera.camera_to_world
    return cam @ T[:3, :3].T + T[:3, 3]


def lift_depth_image(depth_mm: np.ndarray, camera: CameraCalibration, mask: np.ndarray | None = None):
    """World points (N, 3) and their pixels (N, 2; column, row) of a depth image (H, W; millimetres, 0 =
    none), optionally restricted to ``mask`` (H, W bool)."""
    valid = depth_mm > 0
    if mask is not None:
        valid &= mask
    rows, cols = np.nonzero(valid)
    uv = np.column_stack([cols, rows]).astype(np.float64)
    return lift_pixels(uv, depth_mm[rows, cols].astype(np.float64) / 1000.0, camera), uv


def sample_depth(depth_mm: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Depth in metres at sub-pixel positions ``uv`` (nearest pixel; 0 where none or off the image)."""
    uv = np.rint(np.asarray(uv, dtype=np.float64).reshape(-1, 2)).astype(np.int64)
    h, w = depth_mm.shape
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    out = np.zeros(len(uv))
    out[inside] = depth_mm[uv[inside, 1], uv[inside, 0]] / 1000.0
    return out
