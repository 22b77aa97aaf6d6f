"""DP3 as a policy in a plain ManiSkill loop::

    env = make_env("SpotBlockStacking", obs_mode="pointcloud", control_mode="pd_joint_pos")
    agent = DP3Agent(env, load_policy(DP3_CHECKPOINT))
    obs, _ = env.reset(seed=0)
    for _ in range(600):
        obs, reward, terminated, truncated, info = env.step(agent(obs))

Every call returns one ``pd_joint_pos`` action. When its queue of actions is empty the agent predicts a
horizon from the last ``n_obs_steps`` observations and queues the ``n_action_steps`` from the present on.
An observation is the blocks' point cloud (rendered by the agent itself, only on the steps whose
observation a prediction will use, so the loop may step with `cheap_steps`) and the robot's own state
read from ``obs`` (end-effector pose and finger joints); it never reads object poses.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch

from spot_maniskill.baselines.dp3.data import point_features, robot_state
from spot_maniskill.baselines.dp3.model import DP3Policy


def _numpy(x) -> np.ndarray:
    x = x.cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
    return x[0] if x.ndim == 2 else x


class DP3Agent:
    def __init__(self, env, policy: DP3Policy, num_points: int = 512, seed: int = 0):
        self.env, self.policy, self.num_points = env, policy, num_points
        self.generator = torch.Generator().manual_seed(seed)
        self.n_predictions = 0
        self.reset()

    def reset(self) -> None:
        c = self.policy.config
        self.history: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=c.n_obs_steps)
        self.queue: deque[np.ndarray] = deque()

    def observe(self, obs) -> tuple[np.ndarray, np.ndarray]:
        """(points (N, C), state (9,)) of the present step."""
        from spot_maniskill.convert import fixed_size_cloud
        from spot_maniskill.execution.observe import render_cloud

        cloud = render_cloud(self.env)
        cloud = cloud.select(cloud.object_ids >= 0)
        if len(cloud.points) == 0:
            raise RuntimeError("DP3Agent: no block is visible to the cameras")
        xyz, segment = fixed_size_cloud(cloud.points, cloud.object_ids, self.num_points)
        state = robot_state(_numpy(obs["extra"]["tcp_pose"]), _numpy(obs["agent"]["qpos"]))
        return point_features(xyz, segment, self.policy.config.point_channels), state

    def __call__(self, obs) -> np.ndarray:
        c = self.policy.config
        if len(self.queue) < c.n_obs_steps:  # a prediction within n_obs_steps calls reads this step
            self.history.append(self.observe(obs))
        if not self.queue:
            frames = list(self.history)
            frames = [frames[0]] * (c.n_obs_steps - len(frames)) + frames  # pad the episode's start
            points = torch.from_numpy(np.stack([f[0] for f in frames]))[None]
            state = torch.from_numpy(np.stack([f[1] for f in frames]))[None]
            actions = self.policy.predict(points, state, self.generator)[0].numpy()
            first = c.n_obs_steps - 1
            self.queue.extend(actions[first : first + c.n_action_steps])
            self.n_predictions += 1
        return self.queue.popleft().astype(np.float32)
