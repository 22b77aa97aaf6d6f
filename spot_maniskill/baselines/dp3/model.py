"""3D Diffusion Policy (DP3, Ze et al. 2024) in PyTorch: a point-cloud encoder, a state MLP and a 1-D
conditional U-Net that denoises a horizon of actions, with `diffusers`' schedulers (DDPM for training, DDIM
for sampling).

- `PointEncoder` (DP3's "DP3Encoder"): a per-point MLP with LayerNorm and ReLU after each layer, max-pooled
  over the points and projected (with LayerNorm) to ``encoder_dim``.
- `ConditionalUnet1D`: Diffusion Policy's temporal U-Net, residual blocks of two Conv1d-GroupNorm-Mish
  layers with FiLM conditioning (a per-channel scale and bias from the diffusion step's sinusoidal
  embedding and the observation features of ``n_obs_steps`` frames).
- `DP3Policy`: normalisation of states and actions to [-1, 1] (statistics from the training data, saved
  in the checkpoint), the training loss (DDPM, ``prediction_type="sample"``: the network predicts the clean
  action sequence) and `DP3Policy.predict` (DDIM with ``inference_steps`` steps).

A sample is a window of ``horizon`` steps starting ``n_obs_steps - 1`` steps before the present: the policy
sees the clouds and states of the last ``n_obs_steps`` frames and predicts ``horizon`` actions, of which
the ``n_action_steps`` from the present on are executed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class DP3Config:
    point_channels: int = 6
    """Per-point input: xyz (3) and a one-hot of the block's class (3); 3 for xyz alone."""
    encoder_widths: tuple[int, ...] = (64, 128, 256)
    encoder_dim: int = 64
    state_dim: int = 9
    """End-effector position (3), quaternion wxyz (4) and the two finger joints (2)."""
    state_widths: tuple[int, ...] = (64, 64)
    action_dim: int = 8
    """``pd_joint_pos``: seven joint targets and the gripper command."""
    horizon: int = 16
    n_obs_steps: int = 2
    n_action_steps: int = 4
    down_dims: tuple[int, ...] = (128, 256, 512)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128
    train_timesteps: int = 100
    inference_steps: int = 10
    beta_schedule: str = "squaredcos_cap_v2"

    @property
    def obs_feature_dim(self) -> int:
        return self.encoder_dim + self.state_widths[-1]

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> DP3Config:
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


class PointEncoder(nn.Module):
    """(B, N, C) points -> (B, out_dim): shared MLP (Linear, LayerNorm, ReLU) per point, max-pool, projection."""

    def __init__(self, in_channels: int, widths: tuple[int, ...], out_dim: int):
        super().__init__()
        layers, c = [], in_channels
        for w in widths:
            layers += [nn.Linear(c, w), nn.LayerNorm(w), nn.ReLU()]
            c = w
        self.mlp = nn.Sequential(*layers)
        self.project = nn.Sequential(nn.Linear(c, out_dim), nn.LayerNorm(out_dim))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.project(self.mlp(points).max(dim=1).values)


def state_mlp(in_dim: int, widths: tuple[int, ...]) -> nn.Sequential:
    layers, c = [], in_dim
    for i, w in enumerate(widths):
        layers.append(nn.Linear(c, w))
        if i < len(widths) - 1:
            layers.append(nn.ReLU())
        c = w
    return nn.Sequential(*layers)


class SinusoidalEmbedding(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freq = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device) / (half - 1))
        x = t.float()[:, None] * freq[None]
        return torch.cat([x.sin(), x.cos()], dim=-1)


class ConvBlock(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, kernel: int, groups: int):
        super().__init__(
            nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2), nn.GroupNorm(groups, c_out), nn.Mish()
        )


class FiLMResidualBlock(nn.Module):
    """Two conv blocks; the conditioning vector scales and shifts the first one's output per channel."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int, groups: int):
        super().__init__()
        self.first = ConvBlock(c_in, c_out, kernel, groups)
        self.second = ConvBlock(c_out, c_out, kernel, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, bias = self.film(cond)[:, :, None].chunk(2, dim=1)
        h = self.first(x) * scale + bias
        return self.second(h) + self.skip(x)


class ConditionalUnet1D(nn.Module):
    """(B, T, action_dim) noisy actions, (B,) diffusion steps, (B, cond_dim) observation features ->
    (B, T, action_dim). T must be divisible by 2 ** (len(down_dims) - 1)."""

    def __init__(self, action_dim: int, cond_dim: int, config: DP3Config):
        super().__init__()
        d = config.step_embed_dim
        self.step_embed = nn.Sequential(
            SinusoidalEmbedding(d), nn.Linear(d, 4 * d), nn.Mish(), nn.Linear(4 * d, d)
        )
        cond = d + cond_dim
        k, g = config.kernel_size, config.n_groups
        dims = [action_dim, *config.down_dims]
        pairs = list(zip(dims[:-1], dims[1:]))
        self.down = nn.ModuleList()
        for i, (a, b) in enumerate(pairs):
            last = i == len(pairs) - 1
            self.down.append(
                nn.ModuleList(
                    [
                        FiLMResidualBlock(a, b, cond, k, g),
                        FiLMResidualBlock(b, b, cond, k, g),
                        nn.Identity() if last else nn.Conv1d(b, b, 3, stride=2, padding=1),
                    ]
                )
            )
        mid = dims[-1]
        self.mid = nn.ModuleList(
            [FiLMResidualBlock(mid, mid, cond, k, g), FiLMResidualBlock(mid, mid, cond, k, g)]
        )
        self.up = nn.ModuleList()
        for a, b in reversed(pairs[1:]):  # each undoes one downsampling; the first level's skip is unused
            self.up.append(
                nn.ModuleList(
                    [
                        FiLMResidualBlock(2 * b, a, cond, k, g),
                        FiLMResidualBlock(a, a, cond, k, g),
                        nn.ConvTranspose1d(a, a, 4, stride=2, padding=1),
                    ]
                )
            )
        start = config.down_dims[0]
        self.final = nn.Sequential(ConvBlock(start, start, k, g), nn.Conv1d(start, action_dim, 1))

    def forward(self, actions: torch.Tensor, steps: torch.Tensor, obs_features: torch.Tensor) -> torch.Tensor:
        x = actions.transpose(1, 2)
        cond = torch.cat([self.step_embed(steps), obs_features], dim=-1)
        skips = []
        for block1, block2, down in self.down:
            x = block2(block1(x, cond), cond)
            skips.append(x)
            x = down(x)
        for block in self.mid:
            x = block(x, cond)
        for block1, block2, up in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = up(block2(block1(x, cond), cond))
        return self.final(x).transpose(1, 2)


@dataclass
class Normalizer:
    """Per-dimension min-max scaling to [-1, 1] (constant dimensions map to 0)."""

    low: torch.Tensor
    high: torch.Tensor

    @classmethod
    def fit(cls, x: torch.Tensor) -> Normalizer:
        flat = x.reshape(-1, x.shape[-1])
        return cls(flat.min(dim=0).values, flat.max(dim=0).values)

    def _varies(self) -> torch.Tensor:
        return self.high - self.low > 1e-6

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        span = torch.where(self._varies(), self.high - self.low, torch.ones_like(self.low))
        return torch.where(self._varies(), 2.0 * (x - self.low) / span - 1.0, torch.zeros_like(x))

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x + 1.0) / 2.0 * (self.high - self.low) + self.low


@dataclass
class Batch:
    """``points`` (B, n_obs_steps, N, C), ``state`` (B, n_obs_steps, state_dim), ``actions`` (B, horizon,
    action_dim); unnormalised."""

    points: torch.Tensor
    state: torch.Tensor
    actions: torch.Tensor | None = None


class DP3Policy(nn.Module):
    def __init__(self, config: DP3Config, state_norm: Normalizer, action_norm: Normalizer):
        super().__init__()
        self.config = config
        self.encoder = PointEncoder(config.point_channels, config.encoder_widths, config.encoder_dim)
        self.state_mlp = state_mlp(config.state_dim, config.state_widths)
        self.unet = ConditionalUnet1D(config.action_dim, config.obs_feature_dim * config.n_obs_steps, config)
        self.register_buffer("state_low", state_norm.low.float())
        self.register_buffer("state_high", state_norm.high.float())
        self.register_buffer("action_low", action_norm.low.float())
        self.register_buffer("action_high", action_norm.high.float())
        self._schedulers = None

    @property
    def state_norm(self) -> Normalizer:
        return Normalizer(self.state_low, self.state_high)

    @property
    def action_norm(self) -> Normalizer:
        return Normalizer(self.action_low, self.action_high)

    def schedulers(self):
        """(DDPM for training, DDIM for sampling), built once (diffusers is imported here, not at import)."""
        if self._schedulers is None:
            from diffusers import DDIMScheduler, DDPMScheduler

            c = self.config
            kw = dict(
                num_train_timesteps=c.train_timesteps,
                beta_schedule=c.beta_schedule,
                clip_sample=True,
                prediction_type="sample",
            )
            ddim = DDIMScheduler(**kw, set_alpha_to_one=True, steps_offset=0)
            ddim.set_timesteps(c.inference_steps)
            self._schedulers = (DDPMScheduler(**kw), ddim)
        return self._schedulers

    def obs_features(self, points: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """(B, n_obs_steps, N, C), (B, n_obs_steps, state_dim) unnormalised -> (B, n_obs_steps * feature)."""
        B, S = points.shape[:2]
        p = self.encoder(points.reshape(B * S, *points.shape[2:]))
        s = self.state_mlp(self.state_norm.normalize(state).reshape(B * S, -1))
        return torch.cat([p, s], dim=-1).reshape(B, -1)

    def loss(self, batch: Batch, generator: torch.Generator | None = None) -> torch.Tensor:
        ddpm, _ = self.schedulers()
        clean = self.action_norm.normalize(batch.actions)
        noise = torch.randn(clean.shape, generator=generator)
        t = torch.randint(0, self.config.train_timesteps, (len(clean),), generator=generator)
        noisy = ddpm.add_noise(clean, noise, t)
        pred = self.unet(noisy, t, self.obs_features(batch.points, batch.state))
        return nn.functional.mse_loss(pred, clean)

    @torch.no_grad()
    def predict(self, points: torch.Tensor, state: torch.Tensor, generator: torch.Generator | None = None):
        """(B, horizon, action_dim) unnormalised actions for the observation history; the ones to execute
        are ``[:, n_obs_steps - 1 : n_obs_steps - 1 + n_action_steps]``."""
        _, ddim = self.schedulers()
        c = self.config
        cond = self.obs_features(points, state)
        x = torch.randn((len(points), c.horizon, c.action_dim), generator=generator)
        for t in ddim.timesteps:
            pred = self.unet(x, t.expand(len(x)), cond)
            x = ddim.step(pred, t, x, generator=generator).prev_sample
        return self.action_norm.unnormalize(x)

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
