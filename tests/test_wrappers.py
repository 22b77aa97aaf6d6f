"""Each environment runs unchanged under ManiSkill's RecordEpisode (headless mp4) and CPUGymWrapper."""

import numpy as np
import pytest
from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper
from mani_skill.utils.wrappers.record import RecordEpisode

from spot_maniskill.envs import make_env, task_ids

pytestmark = pytest.mark.sim


@pytest.mark.parametrize("env_id", task_ids())
def test_record_episode_writes_mp4_and_trajectory(env_id, tmp_path):
    env = make_env(
        env_id,
        obs_mode="state",
        render_mode="rgb_array",
        human_render_camera_configs=dict(width=128, height=128),
    )
    env = RecordEpisode(env, output_dir=str(tmp_path), save_trajectory=True, save_video=True, video_fps=10)
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    for _ in range(4):
        env.step(zero)
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000
    assert list(tmp_path.glob("*.h5")) and list(tmp_path.glob("*.json"))


@pytest.mark.parametrize("env_id", task_ids())
def test_cpu_gym_wrapper_unbatches(env_id):
    env = CPUGymWrapper(make_env(env_id, obs_mode="state", render_backend="none"), record_metrics=True)
    obs, info = env.reset(seed=1)
    assert isinstance(obs, np.ndarray) and obs.ndim == 1
    obs, reward, terminated, truncated, info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    assert isinstance(reward, float) and isinstance(terminated, bool)
    assert "success" in info and isinstance(info["success"], bool)
    env.close()


def test_captioned_recording_writes_the_step_on_the_frames(tmp_path):
    from spot_maniskill.recording import CaptionedRecordEpisode

    env = CaptionedRecordEpisode(
        make_env("SpotBlockStacking", render_mode="rgb_array"),
        output_dir=str(tmp_path),
        save_trajectory=False,
    )
    env.reset(seed=0)
    plain = env.capture_image()
    assert plain.shape == (512, 512, 3)  # the default render camera frames the arm and the table
    env.caption = ["step 1: move red_block #0 (plan step 1/3)"]
    captioned = env.capture_image()
    changed = np.any(captioned != plain, axis=-1)
    assert changed[:40, :300].mean() > 0.01 and not changed[100:].any()  # text at the top left only
    env.close()


def test_convert_stores_a_fixed_size_segmented_cloud_per_step(tmp_path):
    import json

    import h5py

    from spot_maniskill.convert import main as convert_main

    env = RecordEpisode(
        make_env("SpotTableBussing", obs_mode="state_dict", control_mode="pd_joint_pos"),
        output_dir=str(tmp_path),
        save_trajectory=True,
        trajectory_name="t",
        save_video=False,
    )
    env.reset(seed=2)
    base = env.unwrapped
    M = len(base.objects)
    hold = base.agent.robot.get_qpos()[0, :8].numpy()
    for _ in range(3):
        env.step(hold)
    env.close()
    assert (
        convert_main(
            ["--traj-path", str(tmp_path / "t.h5"), "--obs-mode", "pointcloud", "--num-points", "512"]
        )
        == 0
    )
    with h5py.File(tmp_path / "t.pointcloud.h5") as f:
        xyz, seg = f["traj_0/obs/pointcloud/xyz"][:], f["traj_0/obs/pointcloud/segment"][:]
        assert xyz.shape == (4, 512, 3) and seg.shape == (4, 512)  # the reset and three steps
        assert set(np.unique(seg)) == set(range(M)) | {-1}  # every object and the table, no robot
        assert len(np.unique(xyz[0], axis=0)) == 512
        assert f["traj_0/actions"].shape == (3, 8) and "agent" in f["traj_0/obs"]
    info = json.loads((tmp_path / "t.pointcloud.json").read_text())["env_info"]
    assert info["env_kwargs"]["obs_mode"] == "pointcloud" and info["num_points"] == 512
    assert convert_main(["--traj-path", str(tmp_path / "t.h5"), "--obs-mode", "rgb"]) == 0
    with h5py.File(tmp_path / "t.rgb.h5") as f:
        cams = f["traj_0/obs/sensor_data"]
        assert len(cams) == len(base.cameras) and all(cams[c]["rgb"].shape == (4, 256, 256, 3) for c in cams)
    assert convert_main(["--traj-path", str(tmp_path / "missing.h5"), "--obs-mode", "rgb"]) == 2
    # the objects alone, with the end effector's pose; an interrupted conversion reuses its finished episodes
    from spot_maniskill.convert import convert

    out = convert(tmp_path / "t.h5", "pointcloud", 64, tmp_path / "o.h5", objects_only=True)
    with h5py.File(out) as f:
        assert set(np.unique(f["traj_0/obs/pointcloud/segment"][:])) == set(range(M))
        assert f["traj_0/obs/extra/tcp_pose"].shape == (4, 7)
    settings = {
        "source": str(tmp_path / "t.h5"),
        "obs_mode": "pointcloud",
        "num_points": 64,
        "objects_only": True,
    }
    for stored, kept in ((settings, True), ({**settings, "num_points": 32}, False)):
        parts = tmp_path / "o.parts"
        parts.mkdir()
        (parts / "settings.json").write_text(json.dumps(stored))
        with h5py.File(out) as f, h5py.File(parts / "traj_0.h5", "w") as part:
            f.copy("traj_0", part)
            part["traj_0"].attrs["finished_before"] = True
        convert(tmp_path / "t.h5", "pointcloud", 64, tmp_path / "o.h5", objects_only=True)
        assert not parts.exists()
        with h5py.File(out) as f:
            assert ("finished_before" in f["traj_0"].attrs) == kept  # other settings: rendered again
