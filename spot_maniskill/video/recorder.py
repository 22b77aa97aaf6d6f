"""Record demonstrations as RGB-D video: task-agnostic moves carried out by the Panda, seen by the task's
static cameras (`rig` describes the files).

The demonstrator picks a random feasible move (the env's `sample_demo_move`, from simulator poses: it
plays the person who knows what to move) and the executor carries it out from the segmented cloud, so the
arm occludes the object while it moves, as a hand does. A move that fails (no grasp, dropped, off target)
stays in the video as it happened. Between moves the arm rests at its observation pose for
``RecordConfig.rest_s`` seconds. Frames are taken every ``frame_every`` control steps.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from spot_maniskill import se3
from spot_maniskill.execution.executor import StepExecutor
from spot_maniskill.execution.observe import render_cloud, step_obs_mode
from spot_maniskill.observation import _numpy
from spot_maniskill.video.rig import CameraCalibration, CommandedMove, Rig, save_robot_log

VIDEO_OBS_MODE = "rgb+depth+segmentation+position"
"""The obs mode a recording env is made with: what the cameras write, plus the positions the executor's
point clouds need."""


@dataclass(frozen=True)
class RecordConfig:
    frame_every: int = 2
    """Control steps per frame (ManiSkill's 20 Hz control: 10 frames a second of simulated time)."""
    rest_s: float = 1.0
    """Seconds of simulated time the arm rests at its observation pose before the first move and after
    each move (the stationary periods the extraction looks for)."""


def rig_of(env, config: RecordConfig = RecordConfig()) -> Rig:
    """The env's static cameras as a calibrated rig."""
    base = env.unwrapped
    params = base.get_sensor_params()
    cams = []
    for uid, p in params.items():
        K = _numpy(p["intrinsic_cv"])[0].astype(np.float64)
        ext = np.eye(4)
        ext[:3] = _numpy(p["extrinsic_cv"])[0]
        cfg = base._sensor_configs[uid]
        cams.append(CameraCalibration(uid, int(cfg.width), int(cfg.height), K, ext))
    return Rig(tuple(cams), fps=base.control_freq / config.frame_every)


def segment_labels(env) -> dict[int, dict]:
    """Segment id -> what it is (objects with their class, supports, robot links); the rest is background."""
    base = env.unwrapped
    classes = base.object_class_names
    labels: dict[int, dict] = {}
    for seg_id, oid in base.segmentation_map().items():
        labels[int(seg_id)] = (
            {"object": int(oid), "class": classes[oid]} if oid >= 0 else {"support": "table"}
        )
    for seg_id, entity in base.segmentation_id_map.items():
        if int(seg_id) not in labels and entity.name.startswith("panda_"):
            labels[int(seg_id)] = {"robot": entity.name}
    return labels


class FrameWriter:
    """Writes one episode's camera streams as they come: mp4 per camera, depth and segmentation kept in
    memory (uint16) and written compressed on `close`, with the ground truth beside them."""

    def __init__(self, folder: Path, rig: Rig):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.rig = rig
        fourcc = cv2.VideoWriter_fourcc(*"mp4v")
        self.videos = {
            c.uid: cv2.VideoWriter(str(self.folder / f"{c.uid}.mp4"), fourcc, rig.fps, (c.width, c.height))
            for c in rig.cameras
        }
        self.depth: dict[str, list[np.ndarray]] = {c.uid: [] for c in rig.cameras}
        self.segmentation: dict[str, list[np.ndarray]] = {c.uid: [] for c in rig.cameras}
        self.poses: list[np.ndarray] = []
        self.times: list[float] = []

    def add(self, sensor_data: dict, poses: np.ndarray, t: float) -> int:
        """Add one frame of every camera (``sensor_data``: the env's per-camera textures); its index."""
        for uid in self.videos:
            d = sensor_data[uid]
            rgb = _numpy(d["rgb"])[0]
            self.videos[uid].write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            self.depth[uid].append(np.clip(_numpy(d["depth"])[0, ..., 0], 0, 65535).astype(np.uint16))
            self.segmentation[uid].append(_numpy(d["segmentation"])[0, ..., 0].astype(np.uint16))
        self.poses.append(np.asarray(poses, dtype=np.float64))
        self.times.append(float(t))
        return len(self.times) - 1

    @property
    def n_frames(self) -> int:
        return len(self.times)

    def close(self, labels: dict[int, dict], moves: list[CommandedMove], meta: dict) -> Path:
        """Write the streams, calibration, labels, robot log and ground truth; the ground truth last, so a
        folder with one is complete."""
        for v in self.videos.values():
            v.release()
        for uid in self.videos:
            np.savez_compressed(self.folder / f"{uid}_depth.npz", depth=np.stack(self.depth[uid]))
            np.savez_compressed(
                self.folder / f"{uid}_segmentation.npz", segmentation=np.stack(self.segmentation[uid])
            )
        self.rig.save(self.folder)
        (self.folder / "labels.json").write_text(
            json.dumps({"segments": {str(k): v for k, v in sorted(labels.items())}, "meta": meta}, indent=1)
        )
        save_robot_log(self.folder, moves)
        np.savez_compressed(
            self.folder / "ground_truth.npz", poses=np.stack(self.poses), times=np.asarray(self.times)
        )
        return self.folder


class Recorder:
    """Steps the env with actions while taking a frame every ``frame_every`` control steps."""

    def __init__(self, env, writer: FrameWriter, config: RecordConfig):
        self.env, self.base, self.writer, self.config = env, env.unwrapped, writer, config
        self.steps = 0

    def frame(self) -> int:
        with step_obs_mode(self.env, VIDEO_OBS_MODE):
            data = self.base.get_obs()["sensor_data"]
        poses = self.base.object_poses()[0].cpu().numpy()
        return self.writer.add(data, poses, self.steps / self.base.control_freq)

    def step(self, action: np.ndarray) -> None:
        with step_obs_mode(self.env, "state_dict"):
            self.env.step(action)
        self.steps += 1
        if self.steps % self.config.frame_every == 0:
            self.frame()

    def run(self, actions):
        """Drive a generator of actions; its return value."""
        try:
            action = next(actions)
            while True:
                self.step(action)
                action = next(actions)
        except StopIteration as stop:
            return stop.value

    def rest(self, executor: StepExecutor) -> None:
        n = int(round(self.config.rest_s * self.base.control_freq))
        for _ in range(n):
            self.step(executor.hold_action())


def record_episode(env, folder: Path, seed: int, moves: int, config: RecordConfig = RecordConfig()) -> Path:
    """Reset ``env`` (made with ``obs_mode=VIDEO_OBS_MODE``, ``control_mode="pd_joint_pos"``) to the scene of
    ``seed`` and record ``moves`` demonstrator moves into ``folder``."""
    env.reset(seed=seed, options={"reconfigure": True})
    base = env.unwrapped
    rng = np.random.default_rng(seed)
    writer = FrameWriter(folder, rig_of(env, config))
    recorder = Recorder(env, writer, config)
    executor = StepExecutor(env)
    recorder.frame()
    recorder.rest(executor)
    log = []
    for k in range(moves):
        oid, target = base.sample_demo_move(rng)
        pose0 = se3.pose_to_matrix(base.object_poses()[0, oid].cpu().numpy())
        T = se3.pose_to_matrix(np.asarray(target, dtype=np.float64)) @ se3.invert(pose0)
        first = writer.n_frames
        cloud = render_cloud(env)
        result = recorder.run(executor.step_actions(cloud, oid, T, step_index=k))
        recorder.rest(executor)
        log.append(CommandedMove(k, int(oid), T, first, writer.n_frames - 1, bool(result.ok), result.reason))
    meta = {"env_id": base.spec.id, "seed": int(seed), "moves": moves, "frame_every": config.frame_every}
    return writer.close(segment_labels(env), log, meta)
