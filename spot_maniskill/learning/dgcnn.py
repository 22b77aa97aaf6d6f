"""A small DGCNN encoder (DCP variant: one static kNN graph on the input coordinates, EdgeConv
layers on edge features [x_j - x_i, x_i], max over neighbours, concatenated, projected).

GroupNorm instead of BatchNorm so train/eval behave the same at batch 4 on CPU.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from spot_maniskill.learning.ops import gather, knn


@dataclass
class DGCNNConfig:
    in_dim: int = 3
    widths: tuple[int, ...] = (32, 32, 64, 128)
    emb_dims: int = 128
    k: int = 16


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), nn.GroupNorm(4, cout), nn.LeakyReLU(0.2))


class DGCNN(nn.Module):
    """x (B, N, in_dim) with xyz in the first 3 channels -> per-point features (B, N, emb_dims)."""

    def __init__(self, cfg: DGCNNConfig | None = None, **kw):
        super().__init__()
        self.cfg = cfg = cfg or DGCNNConfig(**kw)
        layers, cin = [], 2 * cfg.in_dim
        for w in cfg.widths:
            layers.append(_block(cin, w))
            cin = w
        self.layers = nn.ModuleList(layers)
        self.proj = nn.Sequential(
            nn.Conv1d(sum(cfg.widths), cfg.emb_dims, 1, bias=False),
            nn.GroupNorm(4, cfg.emb_dims),
            nn.LeakyReLU(0.2),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _, idx = knn(x[..., :3], x[..., :3], self.cfg.k)  # (B, N, k)
        nb = gather(x, idx)  # (B, N, k, C)
        ctr = x.unsqueeze(2).expand_as(nb)
        # (B, 2C, k, N): the max over neighbours then runs along contiguous rows of N points, several
        # times faster than over the short k axis last; the 1x1 convolutions and the norm ignore layout
        e = torch.cat([nb - ctr, ctr], -1).permute(0, 3, 2, 1).contiguous()
        pooled = []
        for layer in self.layers:
            e = layer(e)
            pooled.append(e.amax(2))
        return self.proj(torch.cat(pooled, 1)).transpose(1, 2)
