"""A recorded `spot_maniskill.run` episode replays with ManiSkill's own replay tool: by actions the replay
reproduces the recorded env states exactly and so their success flags, and by env states
(``--use-env-states``) it ends with the recorded success too; the stock command, in a fresh process that
never imported this package, finds the env from the trajectory's metadata, which names the obs mode that
was stored."""

import json

import h5py
import numpy as np
import pytest
import torch
from mani_skill.trajectory import replay_trajectory
from mani_skill.trajectory.utils import dict_to_list_of_dicts

from spot_maniskill import run
from spot_maniskill.envs import make_env
from spot_maniskill.scene import Scene
from spot_maniskill.suites import SCENES_DIR

pytestmark = pytest.mark.sim

SCENE = SCENES_DIR / "block_stacking" / "len1" / "000.json"


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("replay") / "run"
    code = run.main(["--env", "SpotBlockStacking", "--scene", str(SCENE), "--no-video", "--out", str(out)])
    assert code == 0, json.loads((out / "summary.json").read_text())
    return out / "video" / "trajectory.h5"


def _replay(traj, capsys, *flags) -> str:
    """ManiSkill's replay tool in this process (state observations: they do not change the physics)."""
    capsys.readouterr()
    replay_trajectory.main(
        replay_trajectory.parse_args(["--traj-path", str(traj), "-o", "state_dict", *flags])
    )
    return capsys.readouterr().out


def _flat(group) -> dict[str, np.ndarray]:
    out = {}
    group.visititems(lambda name, d: out.update({name: d[:]}) if isinstance(d, h5py.Dataset) else None)
    return out


def test_trajectory_stores_a_reproducible_reset(recording):
    episode = json.loads(recording.with_suffix(".json").read_text())["episodes"][0]
    kwargs = episode["reset_kwargs"]
    # Seeded (an unseeded reset draws the robot's start from the global torch RNG, which replay cannot redo)
    assert kwargs["seed"] == episode["episode_seed"] == 0
    # The scene itself, not a path: the trajectory replays without the scene file
    assert Scene.from_dict(json.loads(kwargs["options"]["scene"])) == Scene.from_dict(
        Scene.load(SCENE).to_dict()
    )
    assert episode["success"] is True


def test_metadata_names_the_stored_observations_and_an_importable_env_id(recording):
    info = json.loads(recording.with_suffix(".json").read_text())["env_info"]
    assert info["env_id"] == "spot_maniskill:SpotBlockStacking-v1"
    assert info["env_kwargs"]["obs_mode"] == "state_dict"
    with h5py.File(recording) as f:
        obs = f["traj_0"]["obs"]
        assert set(obs) == {"agent", "extra"}  # state_dict: no sensor data, no point cloud
        assert obs["extra"]["object_pose"].shape[1:] == (21,)


def test_the_stock_replay_command_replays_by_env_states(recording, tmp_path):
    import shutil
    import subprocess
    import sys

    for suffix in (".h5", ".json"):  # a copy: the replay writes next to the file
        shutil.copy(recording.with_suffix(suffix), tmp_path / f"t{suffix}")
    done = subprocess.run(
        [sys.executable, "-m", "mani_skill.trajectory.replay_trajectory", "--traj-path", str(tmp_path / "t.h5"),
         "--use-env-states"],
        capture_output=True, text=True, timeout=600, cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0 and "Replayed 1 episodes, 1/1" in done.stdout, done.stderr[-2000:]


def test_replay_by_actions_reproduces_states_and_success(recording, capsys):
    out = _replay(recording, capsys, "--save-traj")
    assert "Replayed 1 episodes, 1/1" in out, out
    (replayed,) = recording.parent.glob("trajectory.state_dict.pd_joint_pos.*.h5")
    with h5py.File(recording) as a, h5py.File(replayed) as b:
        ra, rb = a["traj_0"], b["traj_0"]
        np.testing.assert_array_equal(rb["success"][:], ra["success"][:])
        sa, sb = _flat(ra["env_states"]), _flat(rb["env_states"])
        assert sa.keys() == sb.keys()
        for name in sa:  # bit for bit, from the reset state on
            np.testing.assert_array_equal(sb[name], sa[name], err_msg=name)


def test_replay_by_env_states_matches_success(recording, capsys):
    out = _replay(recording, capsys, "--use-env-states")
    assert "Replayed 1 episodes, 1/1" in out, out


def test_restoring_a_settled_state_keeps_objects_asleep(recording):
    """Env states leave out PhysX's sleep flag; objects stored at rest must not be woken by the restore (a
    woken stack jiggles by ~1e-2 m/s on the next step, failing the static check of `evaluate`)."""
    with h5py.File(recording) as f:
        last = dict_to_list_of_dicts(f["traj_0"]["env_states"])[-1]
        action = f["traj_0"]["actions"][-1]
    env = make_env("SpotBlockStacking", obs_mode="state_dict", control_mode="pd_joint_pos")
    try:
        env.reset(seed=0, options={"scene": SCENE})
        env.unwrapped.set_state_dict(last)
        _, _, _, _, info = env.step(action)
        velocities = np.concatenate([a.get_state()[0, 7:].numpy() for a in env.unwrapped.objects])
        assert not velocities.any(), velocities
        assert bool(info["is_static"]) and bool(info["success"])
    finally:
        env.close()
