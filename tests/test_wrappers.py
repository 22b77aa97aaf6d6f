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
