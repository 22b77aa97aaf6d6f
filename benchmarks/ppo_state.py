"""PPO from state observations on a SPOT task, CleanRL-style, on the CPU: how the dense reward's stages
(reach, grasp, lift, place the next object) and ``success_once`` move against env steps.

    .venv/bin/python benchmarks/ppo_state.py --env SpotBlockStacking --kwarg sampler=plan_length \\
        --kwarg plan_length=3 --total-steps 300000 --out benchmarks/results/ppo_state_blocks_len3

A shaping check of `compute_dense_reward`, not a solution of the task: the tasks need several
pick-and-place moves, far more than a short CPU run learns. ``--num-envs`` CPU envs run in one process
(gymnasium's `SyncVectorEnv` over `CPUGymWrapper`), episodes of ``--episode-steps`` control steps in
``--control-mode`` (end-effector translation and gripper by default), ``normalized_dense`` reward.
``--progress`` trains on the reward's change from step to step instead (the plateau of the moves already
done drops out), ``--reward-scale`` scales what is trained on, and ``--normalize-obs`` standardizes the
observations (the joint velocities vary ten times more than the TCP-to-object offsets). Episodes end by
time only; their last step is bootstrapped from the value of the final observation. Writes ``log.jsonl``
(one row per rollout: env steps, the fraction of steps at each stage, the mean TCP-to-next-object
distance, success_once of the episodes that ended, the environment's mean reward, losses, the policy's
action std), ``results.json``, ``curves.png`` and, at the end, the policy (``agent.pt``).

Every ``--eval-every`` rollouts the policy's mean action (no sampling noise, as ManiSkill's PPO example
evaluates) runs ``--eval-episodes`` episodes on separate envs, reset to the same seeds each time; the row's
``eval`` holds the fraction of those episodes that reached each stage at least once, their success_once and
their closest TCP-to-object distance. The training rates above are of noisy actions: with a std of 0.25 the
end-effector target jitters by 2.5 cm a step, the width of the reach stage.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn

STAGES = ("reached", "grasped", "lifted", "placed")
EVAL_SEED = 1_000_000
"""Reset seeds of the evaluation episodes (EVAL_SEED + k), apart from the training envs' seeds."""


def make_envs(
    env_id: str, n: int, episode_steps: int, control_mode: str, seed: int, kwargs: dict
) -> gym.vector.SyncVectorEnv:
    from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper

    from spot_maniskill.envs import make_env

    def one():
        env = make_env(
            env_id,
            obs_mode="state",
            reward_mode="normalized_dense",
            control_mode=control_mode,
            render_backend="none",
            max_episode_steps=episode_steps,
            **kwargs,
        )
        return CPUGymWrapper(env, ignore_terminations=True, record_metrics=True)

    # same-step autoreset: an episode's last step returns the next episode's first observation and its own
    # info under "final_info", as the GAE below assumes
    envs = gym.vector.SyncVectorEnv(
        [one for _ in range(n)], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
    )
    envs.reset(seed=seed)
    return envs


class Agent(nn.Module):
    def __init__(
        self,
        n_obs: int,
        n_act: int,
        width: int = 256,
        log_std: float = -0.5,
        action_bias: torch.Tensor | None = None,
    ):
        super().__init__()

        def mlp(out: int, std: float) -> nn.Sequential:
            layers = [
                nn.Linear(n_obs, width),
                nn.Tanh(),
                nn.Linear(width, width),
                nn.Tanh(),
                nn.Linear(width, out),
            ]
            for layer in layers[::2]:
                nn.init.orthogonal_(layer.weight, np.sqrt(2))
                nn.init.zeros_(layer.bias)
            nn.init.orthogonal_(layers[-1].weight, std)
            return nn.Sequential(*layers)

        self.critic, self.actor = mlp(1, 1.0), mlp(n_act, 0.01)
        if action_bias is not None:  # the initial mean action
            with torch.no_grad():
                self.actor[-1].bias.copy_(action_bias)
        self.log_std = nn.Parameter(torch.full((n_act,), log_std))

    def value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(x).squeeze(-1)

    def act(self, x: torch.Tensor, action: torch.Tensor | None = None):
        dist = torch.distributions.Normal(self.actor(x), self.log_std.exp())
        if action is None:
            action = dist.sample()
        return action, dist.log_prob(action).sum(-1), dist.entropy().sum(-1), self.value(x)


class RunningNorm:
    """Observations scaled by a running mean and variance (CleanRL's `NormalizeObservation`), clipped to
    +-10: the state vector mixes joint angles (~1) with centimetre offsets, which would barely move an
    unnormalized network's first layer."""

    def __init__(self, n: int, clip: float = 10.0):
        self.mean, self.var, self.count, self.clip = torch.zeros(n), torch.ones(n), 1e-4, clip

    def __call__(self, x: torch.Tensor, update: bool = True) -> torch.Tensor:
        if update:
            m, v, k = x.mean(0), x.var(0, unbiased=False), x.shape[0]
            total = self.count + k
            delta = m - self.mean
            self.mean = self.mean + delta * k / total
            self.var = (self.var * self.count + v * k + delta**2 * self.count * k / total) / total
            self.count = total
        return ((x - self.mean) / torch.sqrt(self.var + 1e-8)).clamp(-self.clip, self.clip)


def stages_of(envs) -> np.ndarray:
    """(num_envs, 4) this step's reward stages of each env."""
    return np.array([[bool(e.unwrapped.reward_stages[s][0]) for s in STAGES] for e in envs.envs])


def reach_distances(envs) -> np.ndarray:
    """(num_envs,) this step's distance (m) from the TCP to the object the dense reward leads to."""
    return np.array([float(e.unwrapped.reward_distances["tcp_to_object"][0]) for e in envs.envs])


def evaluate_policy(agent: Agent, envs, norm, episodes: int, seed: int) -> dict:
    """Mean-action episodes on ``envs`` (reset to seeds ``seed``, ``seed + 1``, ...): the fraction that
    reached each stage at least once, success_once, and the median of each episode's closest TCP-to-object
    distance."""
    n, low, high = envs.num_envs, envs.single_action_space.low, envs.single_action_space.high
    once, successes, closest = np.zeros(len(STAGES)), [], []
    for start in range(0, episodes, n):
        obs, _ = envs.reset(seed=[seed + start + i for i in range(n)])
        seen, best, ended = np.zeros((n, len(STAGES)), bool), np.full(n, np.inf), np.zeros(n, bool)
        while not ended.all():
            with torch.no_grad():
                mean = agent.actor(norm(torch.as_tensor(obs, dtype=torch.float32), update=False))
            obs, _, terminated, truncated, info = envs.step(np.clip(mean.numpy(), low, high))
            live = ~ended
            seen[live] |= stages_of(envs)[live]
            best[live] = np.minimum(best[live], reach_distances(envs)[live])
            now = np.logical_or(terminated, truncated) & live
            for i in np.flatnonzero(now):
                successes.append(bool(info["final_info"]["episode"]["success_once"][i]))
            ended |= now
        k = min(n, episodes - start)
        once += seen[:k].sum(0)
        closest += best[:k].tolist()
        successes = successes[: start + k]
    return {
        "episodes": len(closest),
        **{f"{s}_once": float(c / len(closest)) for s, c in zip(STAGES, once, strict=True)},
        "success_once": float(np.mean(successes)),
        "closest_median": float(np.median(closest)),
    }


def train(args: argparse.Namespace) -> dict:
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    kwargs = dict(kv.split("=", 1) for kv in args.kwarg)
    kwargs = {k: int(v) if v.isdigit() else v for k, v in kwargs.items()}
    envs = make_envs(args.env, args.num_envs, args.episode_steps, args.control_mode, args.seed, kwargs)
    eval_envs = None
    if args.eval_every > 0:
        n_eval = min(args.num_envs, args.eval_episodes)
        eval_envs = make_envs(args.env, n_eval, args.episode_steps, args.control_mode, EVAL_SEED, kwargs)
    n_obs, n_act = envs.single_observation_space.shape[0], envs.single_action_space.shape[0]
    low, high = envs.single_action_space.low, envs.single_action_space.high
    bias = torch.zeros(n_act)
    bias[-1] = args.init_gripper  # the Panda's controllers take the gripper command last
    agent = Agent(n_obs, n_act, log_std=args.init_log_std, action_bias=bias)
    opt = torch.optim.Adam(agent.parameters(), lr=args.lr, eps=1e-5)
    T, N = args.rollout, args.num_envs
    obs_buf = torch.zeros(T, N, n_obs)
    act_buf, logp_buf = torch.zeros(T, N, n_act), torch.zeros(T, N)
    rew_buf, done_buf, val_buf = torch.zeros(T, N), torch.zeros(T, N), torch.zeros(T, N)
    final_val_buf = torch.zeros(T, N)  # V(last observation) of the episodes that were cut off at step t
    obs, _ = envs.reset(seed=args.seed)
    norm = RunningNorm(n_obs) if args.normalize_obs else (lambda x, update=True: x)
    obs = norm(torch.as_tensor(obs, dtype=torch.float32))
    done = torch.zeros(N)
    previous = torch.full((N,), float("nan"))  # the last step's dense reward of each env's episode
    steps, t0, log = 0, time.perf_counter(), []
    args.out.mkdir(parents=True, exist_ok=True)
    with (args.out / "log.jsonl").open("w") as fh:
        while steps < args.total_steps:
            stage_counts, successes, distance, env_reward = np.zeros(len(STAGES)), [], 0.0, 0.0
            for t in range(T):
                obs_buf[t], done_buf[t] = obs, done
                with torch.no_grad():
                    action, logp, _, value = agent.act(obs)
                act_buf[t], logp_buf[t], val_buf[t] = action, logp, value
                nxt, reward, terminated, truncated, info = envs.step(np.clip(action.numpy(), low, high))
                stage_counts += stages_of(envs).sum(0)
                distance += float(reach_distances(envs).mean()) / T
                ended = np.logical_or(terminated, truncated)
                final_val_buf[t] = 0.0
                if ended.any() and "final_info" in info:
                    for i in np.flatnonzero(ended):
                        successes.append(bool(info["final_info"]["episode"]["success_once"][i]))
                    last_obs = np.stack([info["final_obs"][i] for i in np.flatnonzero(ended)])
                    with torch.no_grad():
                        last_obs = norm(torch.as_tensor(last_obs, dtype=torch.float32), update=False)
                        final_val_buf[t, torch.as_tensor(np.flatnonzero(ended))] = agent.value(last_obs)
                reward = torch.as_tensor(reward, dtype=torch.float32)
                env_reward += float(reward.mean()) / T
                if args.progress:
                    reward, previous = torch.nan_to_num(reward - previous), reward.clone()
                    previous[torch.as_tensor(ended)] = float("nan")
                rew_buf[t] = reward * args.reward_scale
                obs = norm(torch.as_tensor(nxt, dtype=torch.float32))
                done = torch.as_tensor(ended, dtype=torch.float32)
            steps += T * N
            with torch.no_grad():  # GAE; episodes end by time only, so their last value is bootstrapped
                next_value = agent.value(obs)
                adv, last = torch.zeros(T, N), torch.zeros(N)
                for t in reversed(range(T)):
                    nv = next_value if t == T - 1 else val_buf[t + 1]
                    ended_t = done if t == T - 1 else done_buf[t + 1]
                    nv = torch.where(ended_t > 0, final_val_buf[t], nv)
                    delta = rew_buf[t] + args.gamma * nv - val_buf[t]
                    last = delta + args.gamma * args.gae_lambda * (1.0 - ended_t) * last
                    adv[t] = last
                ret = adv + val_buf
            b_obs, b_act = obs_buf.reshape(-1, n_obs), act_buf.reshape(-1, n_act)
            b_logp, b_adv, b_ret = logp_buf.reshape(-1), adv.reshape(-1), ret.reshape(-1)
            for _ in range(args.epochs):
                for idx in torch.randperm(T * N).chunk(args.minibatches):
                    _, logp, ent, v = agent.act(b_obs[idx], b_act[idx])
                    ratio = (logp - b_logp[idx]).exp()
                    a = (b_adv[idx] - b_adv[idx].mean()) / (b_adv[idx].std() + 1e-8)
                    pg = torch.max(-a * ratio, -a * ratio.clamp(1 - args.clip, 1 + args.clip)).mean()
                    v_loss = 0.5 * ((v - b_ret[idx]) ** 2).mean()
                    loss = pg + 0.5 * v_loss - args.ent_coef * ent.mean()
                    opt.zero_grad()
                    loss.backward()
                    nn.utils.clip_grad_norm_(agent.parameters(), 0.5)
                    opt.step()
            row = {
                "env_steps": steps,
                "seconds": round(time.perf_counter() - t0, 1),
                **{s: float(c / (T * N)) for s, c in zip(STAGES, stage_counts, strict=True)},
                "reach_distance": distance,
                "episodes": len(successes),
                "success_once": float(np.mean(successes)) if successes else None,
                "mean_reward": env_reward,
                "policy_loss": pg.item(),
                "value_loss": v_loss.item(),
                "action_std": float(agent.log_std.detach().exp().mean()),
                "action_mean_abs": float(act_buf.abs().mean()),
            }
            n_updates = len(log) + 1
            if eval_envs is not None and (n_updates % args.eval_every == 0 or steps >= args.total_steps):
                row["eval"] = evaluate_policy(agent, eval_envs, norm, args.eval_episodes, EVAL_SEED)
            log.append(row)
            fh.write(json.dumps(row) + "\n")
            fh.flush()
            print(json.dumps(row), flush=True)
            result = write_results(args, log, completed=steps >= args.total_steps)
    envs.close()
    if eval_envs is not None:
        eval_envs.close()
    stats = {"obs_mean": norm.mean, "obs_var": norm.var} if args.normalize_obs else {}
    torch.save({"agent": agent.state_dict(), **stats}, args.out / "agent.pt")
    return result


def plot_curves(log: list[dict], path: Path) -> None:
    """Stage rates, success_once and the reach distance against env steps (``curves.png``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = np.array([r["env_steps"] for r in log])

    def smooth(v: list[float], w: int = 10) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        return np.convolve(v, np.ones(w) / w, mode="valid") if len(v) >= w else v

    evals = [r for r in log if "eval" in r]
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(15, 3.6))
    for s in (*STAGES, "success_once"):
        v = smooth([r[s] if r[s] is not None else 0.0 for r in log])
        a.plot(steps[len(steps) - len(v) :], v, label=s)
    a.set(
        xlabel="env steps", ylabel="fraction of steps (success: of episodes)", title="stages, 10-rollout mean"
    )
    a.legend(fontsize=8)
    v = smooth([r["reach_distance"] for r in log])
    b.plot(steps[len(steps) - len(v) :], v)
    b.set(xlabel="env steps", ylabel="m", title="TCP to the next object, 10-rollout mean")
    if evals:
        x = [r["env_steps"] for r in evals]
        for s in (*STAGES, "success"):
            c.plot(x, [r["eval"][f"{s}_once"] for r in evals], marker=".", label=s)
    c.set(
        xlabel="env steps",
        ylabel="fraction of episodes",
        title="mean action: stage reached once",
        ylim=(-0.02, 1.02),
    )
    if evals:
        c.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_results(args: argparse.Namespace, log: list[dict], completed: bool) -> dict:
    """results.json after every rollout, so a stopped run says how far it got; curves.png every tenth."""
    machine = f"{platform.machine()}, {os.cpu_count()} CPU cores"
    result = {
        "info": {**{k: str(v) for k, v in vars(args).items()}, "machine": machine, "completed": completed},
        "first": log[0],
        "last": log[-1],
    }
    evals = [r for r in log if "eval" in r]
    if evals:
        result["eval_first"] = {"env_steps": evals[0]["env_steps"], **evals[0]["eval"]}
        result["eval_last"] = {"env_steps": evals[-1]["env_steps"], **evals[-1]["eval"]}
    (args.out / "results.json").write_text(json.dumps(result, indent=1))
    if completed or len(log) % 10 == 0:
        plot_curves(log, args.out / "curves.png")
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="SpotBlockStacking")
    p.add_argument("--total-steps", type=int, default=200_000)
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--episode-steps", type=int, default=50)
    p.add_argument("--control-mode", default="pd_ee_delta_pos", help="the Panda's controller")
    p.add_argument("--rollout", type=int, default=50, help="steps per env per update")
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--gamma", type=float, default=0.8)
    p.add_argument("--gae-lambda", type=float, default=0.9)
    p.add_argument("--epochs", type=int, default=4)
    p.add_argument("--minibatches", type=int, default=4)
    p.add_argument("--clip", type=float, default=0.2)
    p.add_argument(
        "--normalize-obs",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="scale observations by their running mean and std (default off)",
    )
    p.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="train on the dense reward's change from the previous step (0 on an episode's first step) "
        "instead of its value: the staged reward's plateau (the moves already done) drops out",
    )
    p.add_argument(
        "--reward-scale",
        type=float,
        default=1.0,
        help="multiply the training reward by this: the critic's errors must stay below a step's reward",
    )
    p.add_argument("--ent-coef", type=float, default=0.0)
    p.add_argument("--init-log-std", type=float, default=-0.5, help="the policy's initial log std")
    p.add_argument(
        "--init-gripper",
        type=float,
        default=0.5,
        help="the policy's initial mean gripper command in [-1, 1] (-1 closed, 1 open; default 0.5: the "
        "fingers 5.5 cm apart, around a 4 cm block; 0 leaves them 3 cm apart, narrower than the block)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--eval-every",
        type=int,
        default=10,
        help="rollouts between mean-action evaluations (and one at the end); 0: none",
    )
    p.add_argument("--eval-episodes", type=int, default=16, help="episodes per evaluation")
    p.add_argument("--kwarg", action="append", default=[], help="env keyword KEY=VALUE (repeatable)")
    p.add_argument("--out", type=Path, required=True)
    train(p.parse_args(argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
