"""The envs as a ManiSkill user meets them: state observations carry the objects and the goal, and
unsupported robots or reward modes are refused by name."""

import numpy as np
import pytest
import torch

from spot_maniskill.envs import make_env, task_ids

pytestmark = pytest.mark.sim

GOAL_KEY = {
    "SpotBlockStacking-v1": ("goal_stack_order", 3),
    "SpotTableBussing-v1": ("goal_reference", None),  # one-hot over the M objects
    "SpotConstrainedPacking-v1": ("goal_board", 5),
}


@pytest.mark.parametrize("env_id", task_ids())
def test_state_observations_hold_object_poses_and_the_goal(env_id):
    env = make_env(env_id, obs_mode="state_dict", render_backend="none")
    obs, _ = env.reset(seed=3)
    base = env.unwrapped
    M = len(base.objects)
    extra = obs["extra"]
    poses = base.object_poses()
    assert extra["object_pose"].shape == (1, 7 * M)
    assert torch.allclose(extra["object_pose"].reshape(1, M, 7), poses)
    tcp = base.agent.tcp.pose.p
    assert torch.allclose(extra["tcp_to_object_pos"].reshape(1, M, 3), poses[..., :3] - tcp[:, None])
    move = base._next_move(base.get_info())
    assert extra["next_object"].shape == (1, M) and int(extra["next_object"][0].argmax()) == int(move.obj[0])
    next_pos = poses[0, move.obj[0], :3]
    assert torch.allclose(extra["tcp_to_next_object_pos"][0], next_pos - tcp[0])
    assert torch.allclose(extra["next_object_to_target_pos"][0], move.target[0] - next_pos)
    key, width = GOAL_KEY[env_id]
    goal = extra[key]
    assert goal.shape == (1, width or M) and goal.dtype == torch.float32
    if env_id == "SpotBlockStacking-v1":
        scene = base.episode_scene()
        ids = {o.cls: o.id for o in scene.objects}
        assert goal[0].long().tolist() == [ids[c] for c in scene.goal["order"]]
        below = dict(zip(scene.goal["order"][:-1], scene.goal["order"][1:]))
        support = [ids[below[o.cls]] if o.cls in below else -1 for o in scene.objects]
        assert extra["goal_support"][0].long().tolist() == support
    if env_id == "SpotTableBussing-v1":
        assert int(goal[0].argmax()) == int(base.episode_scene().goal["reference"]) and goal.sum() == 1
    # after a step the poses are the new ones, and the flat state holds everything
    obs, *_ = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    assert torch.allclose(obs["extra"]["object_pose"].reshape(1, M, 7), base.object_poses())
    n_robot = sum(v.shape[-1] for v in obs["agent"].values())  # joint positions and velocities
    env.close()
    flat = make_env(env_id, obs_mode="state", render_backend="none")
    state, _ = flat.reset(seed=3)
    goal_width = (width or M) + (M if env_id == "SpotBlockStacking-v1" else 0)  # + goal_support
    assert state.shape == (1, n_robot + 7 + 7 * M + 3 * M + goal_width + M + 3 + 3)
    flat.close()


def test_point_cloud_observations_carry_no_object_state():
    env = make_env("SpotBlockStacking-v1", obs_mode="pointcloud")
    obs, _ = env.reset(seed=0)
    assert set(obs["extra"]) == {"tcp_pose"}
    env.close()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"robot_uids": "fetch"}, "supports robot_uids 'panda' only \\(got 'fetch'\\)"),
        ({"reward_mode": "shaped"}, "supports reward_mode 'sparse', 'dense', 'normalized_dense', 'none' "),
    ],
)
def test_unsupported_robot_or_reward_mode_is_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_env("SpotBlockStacking-v1", render_backend="none", **kwargs)


@pytest.mark.parametrize("env_id", task_ids())
def test_every_reward_mode_steps_and_normalized_dense_lies_in_0_1(env_id):
    rewards = {}
    for mode in ("sparse", "dense", "normalized_dense", "none"):
        env = make_env(env_id, obs_mode="state", reward_mode=mode, control_mode="pd_joint_delta_pos",
                       render_backend="none")  # fmt: skip
        env.reset(seed=1)
        out = [float(env.step(env.action_space.sample() * 0.2)[1][0]) for _ in range(3)]
        assert all(np.isfinite(out)), (mode, out)
        rewards[mode] = out
        env.close()
    assert all(0.0 <= r <= 1.0 for r in rewards["normalized_dense"])
    assert rewards["none"] == [0.0] * 3 and set(rewards["sparse"]) <= {-1.0, 0.0, 1.0}


def test_dense_reward_rises_with_progress_and_peaks_at_success():
    """Block stacking, plan length 1 (red alone, green on blue): two of three moves done; red lifted
    onto green and settled is success, the maximum."""
    import sapien

    env = make_env("SpotBlockStacking", obs_mode="state", reward_mode="normalized_dense",
                   control_mode="pd_joint_pos", sampler="plan_length", plan_length=1, render_backend="none")  # fmt: skip
    env.reset(seed=0)
    base = env.unwrapped
    hold = base.agent.robot.get_qpos()[0, :8].numpy()
    start = float(env.step(hold)[1][0])
    assert 10 / 19 <= start < 14 / 19  # 2 moves of 3 done, the arm away from red
    red, green = base.objects[0], base.objects[1]
    g = green.pose.sp
    red.set_pose(sapien.Pose(g.p + np.array([0.0, 0.0, base.cfg.block_size + 0.002]), g.q))
    for _ in range(30):
        _, reward, terminated, _, info = env.step(hold)
    assert bool(info["success"][0]) and float(reward[0]) == pytest.approx(1.0)
    env.close()


@pytest.mark.parametrize("options", [[], ["--progress", "--reward-scale", "20", "--normalize-obs"]])
def test_the_ppo_script_logs_stage_rates_per_rollout(tmp_path, options):
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    import ppo_state

    ppo_state.main(["--total-steps", "200", "--num-envs", "2", "--rollout", "50", "--episode-steps", "40",
                    "--eval-every", "5", "--eval-episodes", "3", "--out", str(tmp_path), *options])  # fmt: skip
    rows = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == [100, 200]
    assert "eval" not in rows[0] and rows[1]["eval"]["episodes"] == 3  # every 5th rollout and the last
    assert all(0.0 <= v <= 1.0 for k, v in rows[1]["eval"].items() if k.endswith("_once"))
    assert all(0.0 <= r[s] <= 1.0 for r in rows for s in ppo_state.STAGES)
    assert all(0.0 < r["reach_distance"] < 1.5 and 0.0 <= r["mean_reward"] <= 1.0 for r in rows)
    assert rows[-1]["episodes"] == 2 and rows[-1]["success_once"] is not None
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["last"] == rows[-1] and results["info"]["completed"] is True
    saved = torch.load(tmp_path / "agent.pt")
    assert "actor.0.weight" in saved["agent"] and ("obs_mean" in saved) == ("--normalize-obs" in options)


def test_the_ppo_scripts_evaluation_repeats_the_same_episodes():
    """Mean-action evaluation resets to fixed seeds: the same policy scores the same, episode for episode,
    so a change between evaluations is the policy's."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    import ppo_state

    envs = ppo_state.make_envs("SpotBlockStacking", 2, 15, "pd_ee_delta_pos", 0, {})
    torch.manual_seed(0)
    agent = ppo_state.Agent(envs.single_observation_space.shape[0], envs.single_action_space.shape[0])
    torch.nn.init.normal_(agent.actor[-1].weight, std=0.5)  # a policy that moves, so the episodes differ
    runs = [ppo_state.evaluate_policy(agent, envs, lambda x, update=False: x, 3, 7) for _ in range(2)]
    envs.close()
    assert runs[0] == runs[1] and runs[0]["episodes"] == 3
    assert 0.0 < runs[0]["closest_median"] < 1.5


def test_the_ppo_policy_starts_from_the_given_mean_action():
    """``--init-gripper``: the actor's last bias is the initial mean action (the gripper last), so the
    fingers start open around a block instead of 3 cm apart."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    import ppo_state

    bias = torch.tensor([0.0, 0.0, 0.0, 0.5])
    agent = ppo_state.Agent(10, 4, action_bias=bias)
    mean = agent.actor(torch.randn(64, 10))
    assert torch.allclose(mean.mean(0), bias, atol=0.05) and float(mean[:, 3].min()) > 0.3
    plain = ppo_state.Agent(10, 4).actor(torch.randn(64, 10))
    assert float(plain[:, 3].abs().max()) < 0.1


def test_grasped_objects_agrees_with_maniskills_is_grasping_through_a_grasp():
    """The one-pass contact scan gives `Panda.is_grasping` of every object at every step of a scripted
    reach, close and lift of the next block (with steps where it holds the block and where it does not)."""
    env = make_env("SpotBlockStacking", obs_mode="state", reward_mode="normalized_dense",
                   control_mode="pd_ee_delta_pos", sampler="plan_length", plan_length=1, render_backend="none")  # fmt: skip
    env.reset(seed=0)
    base = env.unwrapped
    held = []
    for t in range(40):
        move = base._next_move(base.get_info())
        offset = base.object_poses()[0, move.obj[0], :3] - base.agent.tcp.pose.p[0]
        if t < 20:
            action = torch.cat([torch.clamp(offset * 30, -1, 1), torch.ones(1)])
        else:
            action = torch.tensor([0.0, 0.0, 0.0 if t < 28 else 1.0, -1.0])
        env.step(action.numpy())
        expected = torch.stack([base.agent.is_grasping(a) for a in base.objects], 1)
        assert torch.equal(base.grasped_objects(), expected), t
        held.append(bool(expected.any()))
    assert any(held) and not all(held)
    env.close()
