"""A small PointNet++ encoder (SSG set abstraction with ball query, as in SPOT's PN2Encoder but
narrower): SA1 (FPS ratio, radius, k) -> SA2 -> global SA (max pool) -> global feature, with optional
per-point features by inverse-distance feature propagation.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from spot_maniskill.learning.ops import ball_query, farthest_point_sample, gather, knn


@dataclass
class PointNet2Config:
    in_dim: int = 1  # per-point features besides xyz
    ratios: tuple[float, float] = (0.2, 0.25)
    radii: tuple[float, float] = (0.2, 0.4)
    nsample: int = 32
    mlp1: tuple[int, ...] = (32, 32, 64)
    mlp2: tuple[int, ...] = (64, 64, 128)
    mlp_global: tuple[int, ...] = (128, 256)
    out_dim: int = 256


def _mlp(dims: list[int], conv: bool = True) -> nn.Sequential:
    layers = []
    for a, b in zip(dims[:-1], dims[1:]):
        layers += [nn.Linear(a, b), nn.LayerNorm(b), nn.LeakyReLU(0.2)]
    return nn.Sequential(*layers)


class SetAbstraction(nn.Module):
    def __init__(self, ratio: float, radius: float, nsample: int, cin: int, mlp: tuple[int, ...]):
        super().__init__()
        self.ratio, self.radius, self.nsample = ratio, radius, nsample
        self.mlp = _mlp([cin + 3, *mlp])

    def forward(self, xyz, feat, generator=None):
        B = xyz.shape[0]
        n = max(1, int(round(self.ratio * xyz.shape[1])))
        # one cloud broadcast over the batch (the MDE's actions, the object suggester's masks): its
        # centres and neighbourhoods are the same for every element, so they are found once
        shared = B > 1 and xyz.stride(0) == 0 and generator is None
        geo = xyz[:1] if shared else xyz
        cidx = farthest_point_sample(geo, n, generator=generator, random_start=generator is not None)
        centres = gather(geo, cidx)
        nidx = ball_query(centres, geo, self.radius, self.nsample)
        rel = (gather(geo, nidx) - centres.unsqueeze(2)) / self.radius
        if shared:
            centres, nidx, rel = (t.expand(B, *t.shape[1:]) for t in (centres, nidx, rel))
        g = rel if feat is None else torch.cat([rel, gather(feat, nidx)], -1)
        return centres, self.mlp(g).max(2).values


class PointNet2(nn.Module):
    """xyz (B, N, 3), feat (B, N, in_dim) -> global (B, out_dim) [, per-point (B, N, out_dim)]."""

    def __init__(self, cfg: PointNet2Config | None = None, **kw):
        super().__init__()
        self.cfg = cfg = cfg or PointNet2Config(**kw)
        self.sa1 = SetAbstraction(cfg.ratios[0], cfg.radii[0], cfg.nsample, cfg.in_dim, cfg.mlp1)
        self.sa2 = SetAbstraction(cfg.ratios[1], cfg.radii[1], cfg.nsample, cfg.mlp1[-1], cfg.mlp2)
        self.glob = _mlp([cfg.mlp2[-1] + 3, *cfg.mlp_global, cfg.out_dim])
        self.fp = None

    def enable_point_features(self) -> None:
        c = self.cfg
        self.fp = _mlp([c.out_dim + c.mlp2[-1] + c.mlp1[-1] + c.in_dim + 3, c.out_dim, c.out_dim])

    def forward(self, xyz, feat=None, generator=None, point_features: bool = False):
        x1, f1 = self.sa1(xyz, feat, generator)
        x2, f2 = self.sa2(x1, f1, generator)
        g = self.glob(torch.cat([x2, f2], -1)).max(1).values
        if not point_features:
            return g
        if self.fp is None:
            raise RuntimeError("call enable_point_features() before asking for per-point features")

        def interp(src_xyz, src_f):
            d, idx = knn(xyz, src_xyz, 3)
            w = 1.0 / (d + 1e-8)
            w = w / w.sum(-1, keepdim=True)
            return (gather(src_f, idx) * w.unsqueeze(-1)).sum(2)

        parts = [interp(x2, f2), interp(x1, f1), xyz, g.unsqueeze(1).expand(-1, xyz.shape[1], -1)]
        parts.insert(2, feat if feat is not None else xyz.new_zeros(*xyz.shape[:2], self.cfg.in_dim))
        return g, self.fp(torch.cat(parts, -1))
