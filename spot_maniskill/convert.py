"""`python -m spot_maniskill.convert --traj-path T.h5 --obs-mode pointcloud [--num-points 1024]`: a recorded
trajectory (`spot_maniskill.run`, or any RecordEpisode file of these envs) as a dataset of point clouds
or images, by restoring every recorded env state and rendering the cameras.

``pointcloud`` stores, per step, the segmented cloud the planner sees (the task's objects, and the table
and shelf cropped to the workspace; robot and background dropped) at a fixed ``--num-points`` by
farthest-point sampling: ``obs/pointcloud/xyz`` (T, N, 3) float32 and ``obs/pointcloud/segment`` (T, N)
int16 (object ids 0..M-1, -1 table, -2 shelf; ``--objects-only``: the objects' points alone). ManiSkill's own conversion keeps every camera pixel,
about 131k points a step. ``rgb`` stores each camera's image (``obs/sensor_data/<camera>/rgb``, (T, H, W, 3)
uint8). Both keep ``obs/agent`` (joints, velocities), ``obs/extra/tcp_pose`` (the end effector's pose), the actions, env states and success flags, and write
``T.<mode>.h5`` and ``.json`` beside the input (``--out`` to choose), with the obs mode and point count
in the JSON's ``env_info``. Episodes are converted one by one into ``T.<mode>.parts/`` and joined at the
end, so an interrupted conversion resumes after the last whole episode.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np

from spot_maniskill.cli import EXIT_CODES, UsageError, run_cli

MODES = ("pointcloud", "rgb")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m spot_maniskill.convert", description=__doc__.splitlines()[0], epilog=EXIT_CODES
    )
    p.add_argument("--traj-path", type=Path, required=True, help="a trajectory .h5 (its .json beside it)")
    p.add_argument("--obs-mode", choices=MODES, required=True)
    p.add_argument("--num-points", type=int, default=1024, help="points per frame (pointcloud)")
    p.add_argument(
        "--objects-only", action="store_true", help="pointcloud: the task's objects alone (no table or shelf)"
    )
    p.add_argument("--out", type=Path, default=None, help="output .h5 (default: beside the input)")
    p.add_argument("--no-progress", action="store_true")
    return p.parse_args(argv)


def fixed_size_cloud(xyz: np.ndarray, segment: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points of a cloud by farthest-point sampling from its first point (deterministic); a cloud
    with fewer points repeats its farthest-point order."""
    import torch

    from spot_maniskill.learning.ops import farthest_point_sample

    if len(xyz) == 0:
        raise ValueError("empty cloud")
    idx = farthest_point_sample(torch.from_numpy(xyz[None].astype(np.float32)), n, random_start=False)[0]
    idx = idx.numpy()
    return xyz[idx].astype(np.float32), segment[idx].astype(np.int16)


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _write_episode(dst, name: str, group, obs_mode: str, frames: list) -> None:
    """One converted episode: the source's actions, flags, env states and robot state, the rendered frames."""
    g = dst.create_group(name)
    for key in ("actions", "success", "terminated", "truncated"):
        if key in group:
            group.copy(key, g)
    group.copy("env_states", g)
    o = g.create_group("obs")
    group["obs"].copy("agent", o)
    if "extra/tcp_pose" in group["obs"]:  # the robot's own state
        group["obs"].copy("extra/tcp_pose", o, name="extra/tcp_pose")
    if obs_mode == "pointcloud":
        o.create_dataset("pointcloud/xyz", data=np.stack([f[0] for f in frames]), compression="gzip")
        o.create_dataset("pointcloud/segment", data=np.stack([f[1] for f in frames]))
    else:
        for cam in frames[0]:
            o.create_dataset(
                f"sensor_data/{cam}/rgb", data=np.stack([f[cam] for f in frames]), compression="gzip"
            )


def convert(
    traj_path: Path,
    obs_mode: str,
    num_points: int = 1024,
    out: Path | None = None,
    objects_only: bool = False,
    progress: bool = False,
) -> Path:
    """Write the converted dataset; returns its .h5 path. ``objects_only``: point clouds of the task's
    objects alone (no table or shelf points); ``progress``: a bar over the rendered frames."""
    import h5py
    from mani_skill.trajectory.utils import dict_to_list_of_dicts
    from tqdm import tqdm

    from spot_maniskill.envs import make_env
    from spot_maniskill.execution.observe import step_obs_mode
    from spot_maniskill.observation import cloud_from_observation

    meta_path = traj_path.with_suffix(".json")
    for path in (traj_path, meta_path):
        if not path.is_file():
            raise UsageError(f"--traj-path: {path} does not exist")
    if obs_mode == "pointcloud" and num_points < 1:
        raise UsageError(f"--num-points: must be at least 1 (got {num_points})")
    meta = json.loads(meta_path.read_text())
    info = meta["env_info"]
    out = out or traj_path.with_suffix(f".{obs_mode}.h5")
    kwargs = {k: v for k, v in info["env_kwargs"].items() if k not in ("obs_mode", "render_mode")}
    env = make_env(info["env_id"].split(":")[-1], obs_mode=obs_mode, **kwargs)
    base = env.unwrapped
    parts = out.with_suffix(".parts")
    settings = {
        "source": str(traj_path),
        "obs_mode": obs_mode,
        "num_points": num_points,
        "objects_only": objects_only,
    }
    if parts.is_dir() and _read_json(parts / "settings.json") != settings:
        shutil.rmtree(parts)  # converted with other settings: not reusable
    parts.mkdir(parents=True, exist_ok=True)
    (parts / "settings.json").write_text(json.dumps(settings))
    todo = [e for e in meta["episodes"] if not (parts / f"traj_{e['episode_id']}.h5").is_file()]
    n_states = sum(int(e.get("elapsed_steps", 0)) + 1 for e in todo)
    bar = tqdm(total=n_states, desc=f"render {obs_mode}", unit="frame", disable=not progress)
    try:
        with h5py.File(traj_path) as src:
            for episode in todo:
                name = f"traj_{episode['episode_id']}"
                group = src[name]
                reset = dict(episode.get("reset_kwargs", {}))
                env.reset(**reset)
                frames = []
                for state in dict_to_list_of_dicts(group["env_states"]):
                    bar.update()
                    base.set_state_dict(state)
                    with step_obs_mode(env, obs_mode):
                        obs = base.get_obs()
                    if obs_mode == "pointcloud":
                        cloud = cloud_from_observation(obs, base.segmentation_map(), base.object_class_names)
                        if objects_only:
                            cloud = cloud.select(cloud.object_ids >= 0)
                        frames.append(fixed_size_cloud(cloud.points, cloud.object_ids, num_points))
                    else:
                        frames.append(
                            {c: np.asarray(d["rgb"][0].cpu()) for c, d in obs["sensor_data"].items()}
                        )
                tmp = parts / f"{name}.h5.tmp"
                with h5py.File(tmp, "w") as dst:
                    _write_episode(dst, name, group, obs_mode, frames)
                tmp.replace(parts / f"{name}.h5")  # an interrupted run resumes after the last whole episode
    finally:
        bar.close()
        env.close()
    with h5py.File(out.with_suffix(".h5.tmp"), "w") as dst:
        for episode in meta["episodes"]:
            name = f"traj_{episode['episode_id']}"
            with h5py.File(parts / f"{name}.h5") as part:
                part.copy(name, dst)
    out.with_suffix(".h5.tmp").replace(out)
    shutil.rmtree(parts)
    info = {**info, "env_kwargs": {**info["env_kwargs"], "obs_mode": obs_mode}}
    if obs_mode == "pointcloud":
        info["num_points"] = num_points
    out.with_suffix(".json").write_text(json.dumps({**meta, "env_info": info}, indent=2))
    return out


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)

    def body() -> int:
        path = convert(
            args.traj_path,
            args.obs_mode,
            args.num_points,
            args.out,
            args.objects_only,
            progress=not args.no_progress,
        )
        print(f"wrote {path} and {path.with_suffix('.json')}")
        return 0

    return run_cli(body, out=None)


if __name__ == "__main__":
    raise SystemExit(main())
