"""Object suggester: which object to move next (the SPOT paper's object suggester).

PointNet++ over the movable-object points (fixed count, mean-centred), one binary query-mask channel;
one sigmoid score per object; p_i = s_i / sum_j s_j. All objects of a cloud are one batch (same
points, different masks). Trained with BCE; label 1 iff the object was free to move before the demo's
move (nothing on or in it: the demos' ``free_mask``), or, for data without that label, iff it was the
moved object (the paper's label, which is ambiguous whenever several objects are free).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from spot_maniskill.cloud import SegmentedCloud
from spot_maniskill.learning.data import fixed_size_indices
from spot_maniskill.learning.pointnet2 import PointNet2, PointNet2Config


@dataclass
class ObjectSuggesterConfig:
    n_points: int = 512
    """Points of the movable-object cloud (the paper: 1024; 512 halves the cost per call)."""
    encoder: PointNet2Config = field(default_factory=lambda: PointNet2Config(in_dim=1))
    hidden: tuple[int, ...] = (128, 64)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ObjectSuggesterConfig:
        d = dict(d)
        d["encoder"] = PointNet2Config(
            **{k: tuple(v) if isinstance(v, list) else v for k, v in d["encoder"].items()}
        )
        d["hidden"] = tuple(d["hidden"])
        return cls(**d)


class ObjectSuggester(nn.Module):
    def __init__(self, cfg: ObjectSuggesterConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or ObjectSuggesterConfig()
        self.encoder = PointNet2(cfg.encoder)
        dims = [cfg.encoder.out_dim, *cfg.hidden]
        layers = []
        for a, b in zip(dims[:-1], dims[1:]):
            layers += [nn.Linear(a, b), nn.LeakyReLU(0.2)]
        self.head = nn.Sequential(*layers, nn.Linear(dims[-1], 1))

    def forward(self, xyz: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """xyz (B, N, 3) centred, mask (B, N) in {0,1} -> logits (B,)."""
        return self.head(self.encoder(xyz, mask.unsqueeze(-1).float())).squeeze(-1)

    def encode_inputs(self, cloud: SegmentedCloud, rng: np.random.Generator):
        """-> (xyz (M, N, 3), mask (M, N), object ids [M]) for the M visible movable objects."""
        objects = cloud.without_supports()
        ids = objects.movable_ids
        idx = fixed_size_indices(len(objects), self.cfg.n_points, rng)
        pts = objects.points[idx]
        seg = objects.object_ids[idx]
        xyz = torch.from_numpy(pts - pts.mean(0, keepdims=True)).float()
        mask = torch.from_numpy(np.stack([seg == i for i in ids]).astype(np.float32))
        return xyz.unsqueeze(0).expand(len(ids), -1, -1), mask, ids

    @torch.no_grad()
    def scores(self, cloud: SegmentedCloud, seed: int = 0) -> dict[int, float]:
        """{object id: sigmoid score} over visible movable objects (> 0.5: free to move)."""
        self.eval()
        xyz, mask, ids = self.encode_inputs(cloud, np.random.default_rng(seed))
        s = torch.sigmoid(self(xyz, mask)).double()
        return {int(i): float(v) for i, v in zip(ids, s)}

    def probabilities(self, cloud: SegmentedCloud, seed: int = 0) -> dict[int, float]:
        """{object id: probability} over visible movable objects (sigmoid scores normalised to sum 1)."""
        return normalise(self.scores(cloud, seed))


def normalise(scores: dict[int, float]) -> dict[int, float]:
    """p_i = s_i / sum_j s_j (uniform if every score is 0)."""
    total = sum(scores.values())
    return {i: (v / total if total > 0 else 1.0 / len(scores)) for i, v in scores.items()}
