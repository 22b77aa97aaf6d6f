"""DP3's training data: the collected demonstrations (`collect.py`) as fixed-size observation windows.

An observation is the blocks' point cloud (``num_points`` points: xyz, and with ``point_channels`` 6 a
one-hot of each point's block) and the robot's state (end-effector position and wxyz quaternion, the two
finger joints). A training sample at step t holds the observations of steps t - n_obs_steps + 1 .. t and the
``horizon`` actions from step t - n_obs_steps + 1 on; indices before the first step or after the last repeat
the first or last one, as Diffusion Policy pads its sequences.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from spot_maniskill.baselines.dp3.model import Batch, DP3Config
from spot_maniskill.cli import UsageError

N_CLASSES = 3
"""Block classes the one-hot channel encodes (ids 0..2: red, green, blue)."""


class DemoDataError(UsageError):
    pass


@dataclass
class Demo:
    points: np.ndarray  # (T + 1, N, 3) float32
    segment: np.ndarray  # (T + 1, N) int
    state: np.ndarray  # (T + 1, state_dim) float32
    actions: np.ndarray  # (T, action_dim) float32

    def __len__(self) -> int:
        return len(self.actions)


def robot_state(tcp_pose: np.ndarray, qpos: np.ndarray) -> np.ndarray:
    """(..., 9): the end effector's pose (position, wxyz quaternion) and the two finger joints."""
    return np.concatenate([tcp_pose[..., :7], qpos[..., 7:9]], axis=-1).astype(np.float32)


def point_features(xyz: np.ndarray, segment: np.ndarray, channels: int) -> np.ndarray:
    """(..., N, channels): xyz, then (channels 6) a one-hot of the point's block id."""
    if channels == 3:
        return xyz.astype(np.float32)
    onehot = np.eye(N_CLASSES, dtype=np.float32)[np.clip(segment, 0, N_CLASSES - 1)]
    return np.concatenate([xyz.astype(np.float32), onehot], axis=-1)


def load_demos(folder: Path) -> list[Demo]:
    """The successful demonstrations of a `collect` folder (``collect.json`` and its point-cloud dataset)."""
    import h5py

    report_path = folder / "collect.json"
    if not report_path.is_file():
        raise DemoDataError(
            f"{report_path} does not exist: run `python -m spot_maniskill.baselines.dp3 collect`"
        )
    report = json.loads(report_path.read_text())
    data_path = folder / report["dataset"]
    if not data_path.is_file():
        raise DemoDataError(f"{data_path} (named by {report_path}) does not exist")
    demos = []
    with h5py.File(data_path) as f:
        for d in report["demos"]:
            if not d["used"]:
                continue
            g = f[f"traj_{d['episode']}"]
            obs = g["obs"]
            demos.append(
                Demo(
                    points=obs["pointcloud/xyz"][:],
                    segment=obs["pointcloud/segment"][:].astype(np.int64),
                    state=robot_state(obs["extra/tcp_pose"][:], obs["agent/qpos"][:]),
                    actions=g["actions"][:].astype(np.float32),
                )
            )
    if not demos:
        raise DemoDataError(f"{report_path}: no successful demonstration to train on")
    return demos


class WindowDataset:
    """Every (demonstration, step) window of ``config``'s horizons."""

    def __init__(self, demos: list[Demo], config: DP3Config):
        self.demos, self.config = demos, config
        self.index = [(i, t) for i, d in enumerate(demos) for t in range(len(d))]

    def __len__(self) -> int:
        return len(self.index)

    def window(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c = self.config
        d_i, t = self.index[k]
        d = self.demos[d_i]
        start = t - c.n_obs_steps + 1
        obs = np.clip(np.arange(start, t + 1), 0, len(d.points) - 1)
        act = np.clip(np.arange(start, start + c.horizon), 0, len(d) - 1)
        pts = point_features(d.points[obs], d.segment[obs], c.point_channels)
        return pts, d.state[obs], d.actions[act]

    def batch(self, indices: np.ndarray) -> Batch:
        pts, state, act = zip(*(self.window(int(k)) for k in indices))
        return Batch(
            torch.from_numpy(np.stack(pts)),
            torch.from_numpy(np.stack(state)),
            torch.from_numpy(np.stack(act)),
        )

    def all_states(self) -> torch.Tensor:
        return torch.from_numpy(np.concatenate([d.state for d in self.demos]))

    def all_actions(self) -> torch.Tensor:
        return torch.from_numpy(np.concatenate([d.actions for d in self.demos]))
