"""The DP3 baseline: network shapes, a training step, data windows, checkpoints and acting in the env."""

import json

import numpy as np
import pytest
import torch

from spot_maniskill.baselines.dp3.data import Demo, WindowDataset, point_features, robot_state
from spot_maniskill.baselines.dp3.model import Batch, DP3Config, DP3Policy, Normalizer
from spot_maniskill.baselines.dp3.train import PolicyCheckpointError, load_policy, save_policy

SMALL = DP3Config(
    encoder_widths=(16, 32), encoder_dim=16, state_widths=(16, 16), down_dims=(16, 32), step_embed_dim=16
)


def small_policy(config: DP3Config = SMALL) -> DP3Policy:
    torch.manual_seed(0)
    return DP3Policy(
        config,
        Normalizer(torch.zeros(config.state_dim), torch.ones(config.state_dim)),
        Normalizer(-2 * torch.ones(config.action_dim), 2 * torch.ones(config.action_dim)),
    )


def random_batch(config: DP3Config, b: int = 4, n: int = 64) -> Batch:
    g = torch.Generator().manual_seed(1)
    return Batch(
        torch.randn((b, config.n_obs_steps, n, config.point_channels), generator=g),
        torch.rand((b, config.n_obs_steps, config.state_dim), generator=g),
        4 * torch.rand((b, config.horizon, config.action_dim), generator=g) - 2,
    )


def test_forward_and_sampling_shapes():
    policy = small_policy()
    b = random_batch(SMALL)
    noisy = torch.randn(4, SMALL.horizon, SMALL.action_dim)
    out = policy.unet(noisy, torch.tensor([0, 5, 50, 99]), policy.obs_features(b.points, b.state))
    assert out.shape == noisy.shape
    actions = policy.predict(b.points[:2], b.state[:2], torch.Generator().manual_seed(0))
    assert actions.shape == (2, SMALL.horizon, SMALL.action_dim)
    # DDIM with clipped samples stays inside the action range the normaliser was fitted on
    assert float(actions.abs().max()) <= 2.0 + 1e-5


def test_a_training_step_lowers_the_loss_on_a_fixed_batch():
    policy = small_policy()
    batch = random_batch(SMALL)
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-3)

    def loss():
        return policy.loss(batch, torch.Generator().manual_seed(0))  # the same noise and steps each time

    before = loss()
    opt.zero_grad()
    before.backward()
    opt.step()
    assert float(loss().detach()) < float(before.detach())


def test_normalizer_round_trip_and_constant_dimensions():
    x = torch.tensor([[0.0, 5.0, 1.0], [2.0, 5.0, 3.0]])
    n = Normalizer.fit(x)
    y = n.normalize(x)
    assert torch.allclose(y[:, 0], torch.tensor([-1.0, 1.0])) and torch.all(y[:, 1] == 0)
    assert torch.allclose(n.unnormalize(y), x)


def test_windows_pad_the_episode_start_and_end():
    T, N = 5, 8
    demo = Demo(
        points=np.arange(T + 1, dtype=np.float32)[:, None, None] * np.ones((1, N, 3), np.float32),
        segment=np.zeros((T + 1, N), dtype=np.int64),
        state=np.arange(T + 1, dtype=np.float32)[:, None] * np.ones((1, 9), np.float32),
        actions=np.arange(T, dtype=np.float32)[:, None] * np.ones((1, 8), np.float32),
    )
    ds = WindowDataset([demo], DP3Config(horizon=4, n_obs_steps=2))
    assert len(ds) == T
    pts, state, act = ds.window(0)
    assert pts.shape == (2, N, 6) and state[:, 0].tolist() == [0, 0] and act[:, 0].tolist() == [0, 0, 1, 2]
    _, state, act = ds.window(4)
    assert state[:, 0].tolist() == [3, 4] and act[:, 0].tolist() == [3, 4, 4, 4]
    feats = point_features(np.zeros((2, 3)), np.array([0, 2]), 6)
    assert feats[:, 3:].tolist() == [[1, 0, 0], [0, 0, 1]]
    assert robot_state(np.arange(7.0), np.arange(9.0)).tolist() == [0, 1, 2, 3, 4, 5, 6, 7, 8]


def test_checkpoint_round_trip_and_missing_checkpoint_names_the_command(tmp_path):
    policy = small_policy()
    save_policy(policy, tmp_path / "dp3.pt", {"kind": "dp3"})
    loaded = load_policy(tmp_path / "dp3.pt")
    b = random_batch(SMALL)
    g = lambda: torch.Generator().manual_seed(3)  # noqa: E731
    # float16 weights on disk: close actions (a random net's to 0.01; the trained policy's joints to 2 mrad)
    torch.testing.assert_close(
        loaded.predict(b.points, b.state, g()),
        policy.eval().predict(b.points, b.state, g()),
        rtol=0,
        atol=2e-2,
    )
    assert all(p.dtype == torch.float32 for p in loaded.parameters())
    with pytest.raises(PolicyCheckpointError, match="python -m spot_maniskill.baselines.dp3 train"):
        load_policy(tmp_path / "missing.pt")


def test_cli_missing_checkpoint_and_demos_exit_2(tmp_path, capsys):
    from spot_maniskill.baselines.dp3.__main__ import main

    code = main(
        [
            "evaluate",
            "--checkpoint",
            str(tmp_path / "none.pt"),
            "--suite",
            "block_stacking/len2",
            "--out",
            str(tmp_path / "e"),
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and "none.pt does not exist" in err and "dp3 train" in err
    code = main(["train", "--data", str(tmp_path / "nodemos"), "--out", str(tmp_path / "m.pt")])
    err = capsys.readouterr().err
    assert code == 2 and "collect.json does not exist" in err


def test_a_loaded_policy_acts_in_the_env(tmp_path):
    """DP3Agent in a plain ManiSkill loop: a prediction at the first step and one every n_action_steps."""
    from spot_maniskill.baselines.dp3.agent import DP3Agent
    from spot_maniskill.envs import make_env
    from spot_maniskill.execution.observe import cheap_steps

    save_policy(small_policy(), tmp_path / "dp3.pt", {"kind": "dp3"})
    policy = load_policy(tmp_path / "dp3.pt")
    env = make_env("SpotBlockStacking", obs_mode="pointcloud", control_mode="pd_joint_pos")
    try:
        agent = DP3Agent(env, policy, num_points=64)
        with cheap_steps(env):
            obs, _ = env.reset(seed=0)
            q0 = obs["agent"]["qpos"].clone()
            for _ in range(SMALL.n_action_steps + 1):
                action = agent(obs)
                assert action.shape == (8,) and np.isfinite(action).all()
                obs, *_ = env.step(action)
        assert agent.n_predictions == 2
        assert not torch.allclose(obs["agent"]["qpos"], q0)  # the arm moved
    finally:
        env.close()


def test_symbolic_state_and_moves_to_goal_read_a_scene():
    from spot_maniskill.envs import make_env
    from spot_maniskill.suites import load_suite

    scenes = [load_suite(f"block_stacking/{s}")[0] for s in ("piles", "len2", "len3", "len4")]
    env = make_env("SpotBlockStacking", obs_mode="state", render_backend="none")
    try:
        for scene in scenes:
            env.reset(seed=0, options={"scene": scene, "reconfigure": True})
            assert env.unwrapped.symbolic_state() == frozenset(tuple(p) for p in scene.meta["piles"])
            assert env.unwrapped.moves_to_goal() == scene.meta["plan_length"], scene.meta
    finally:
        env.close()


def test_evaluate_writes_benchmark_rows_and_resumes(tmp_path):
    from spot_maniskill.baselines.dp3.evaluate import EvalConfig, evaluate
    from spot_maniskill.benchmark import read_rows

    save_policy(small_policy(), tmp_path / "dp3.pt", {"kind": "dp3"})
    cfg = EvalConfig(max_steps_per_move=3, num_points=64)
    args = (tmp_path / "dp3.pt", ["block_stacking/len1/000.json"], [0], tmp_path / "eval", cfg)
    agg = evaluate(*args, progress=False)
    (row,) = read_rows(tmp_path / "eval" / "rows.jsonl")
    assert row["planner"] == "dp3" and row["plan_length_optimal"] == 1 and "error" not in row, row
    assert row["exec_closed"] is False and row["exec_closed_completion"] == 0.0 and row["env_steps"] == 3
    assert agg["by_planner"]["dp3"]["exec_closed"]["n_runs"] == 1
    assert agg["by_length"]["dp3"]["1"]["exec_closed_completion"] == 0.0
    evaluate(*args, progress=False)  # everything has a row: nothing runs again
    assert len(read_rows(tmp_path / "eval" / "rows.jsonl")) == 1
    assert "exec_closed_completion" in (tmp_path / "eval" / "results.md").read_text()


def test_collect_refuses_a_folder_collected_with_other_settings(tmp_path):
    from dataclasses import asdict

    from spot_maniskill.baselines.dp3.collect import CollectConfig, collect
    from spot_maniskill.cli import UsageError

    other = asdict(CollectConfig(n_demos=5))
    (tmp_path / "collect.json").write_text(json.dumps({"config": other, "dataset": None, "demos": []}))
    with pytest.raises(UsageError, match="collected with"):
        collect(tmp_path, CollectConfig(n_demos=6), progress=False)


def test_the_shipped_checkpoint_is_the_paper_setting_and_its_manifest_describes_it():
    from spot_maniskill.baselines.dp3.train import SHIPPED_CHECKPOINT, manifest_path

    policy = load_policy(SHIPPED_CHECKPOINT)
    manifest = json.loads(manifest_path(SHIPPED_CHECKPOINT).read_text())
    c = policy.config
    assert (c.n_obs_steps, c.n_action_steps, c.inference_steps) == (2, 4, 10)
    assert manifest["n_parameters"] == policy.n_parameters()
    assert manifest["data"]["n_demos"] >= 23 and manifest["steps"] == manifest["train_config"]["steps"]
