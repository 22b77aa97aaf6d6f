"""Dense categorical placement head: the cheap, fast placement suggester (the default).

One DGCNN over the whole scene (anchor + action points, with an is-action channel) in the canonical
frame of `placement.py`, plus a global action-shape feature (tiny PointNet on the action centred on
its centroid). The DGCNN sees only its k nearest neighbours, a few cm in a large scene, so two
context stages follow (both optional; checkpoints saved without them load with them off): a wide EdgeConv over the
``context_k`` nearest points (whether a dish carries something, where the free shelf slot is), and
per-object pooling over each anchor segment (every point knows its whole object's shape). Per *anchor*
point it predicts
  - a logit: "the object's goal centroid is near here" (target: softmax(-d^2 / sigma^2) over anchor
    points, d = distance to the demo's goal centroid; cross-entropy, a proper scoring rule, so scenes
    whose demos go to different places teach a mixture),
  - a 3-d offset from the point to the goal centroid,
  - yaw-bin logits of the rotation to apply, over the class's symmetry period (cubes: 90 deg; order 0
    classes (plates, bowls) get no yaw loss and keep their yaw).
Inference: one forward pass; k picks by radius NMS on the softmax; each sample's probability is the
softmax mass inside the radius (its mode mass, renormalised over the k); pose = point + offset with
the arg-max yaw bin.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from spot_maniskill.learning.dgcnn import DGCNN, DGCNNConfig
from spot_maniskill.learning.ops import gather, knn, to_transform, wrap_angle, yaw_matrix
from spot_maniskill.learning.placement import PlacementBatch
from spot_maniskill.symmetry import yaw_period


@dataclass
class DenseHeadConfig:
    n_action: int = 128
    n_anchor: int = 384
    encoder: DGCNNConfig = field(
        default_factory=lambda: DGCNNConfig(in_dim=4, widths=(32, 32, 64, 128), emb_dims=128)
    )
    action_dims: int = 128
    yaw_bins: int = 18
    sigma: float = 0.02
    w_offset: float = 100.0  # offsets in metres: 1 cm error -> 0.01 loss
    w_yaw: float = 0.2
    nms_radius: float = 0.03
    context_k: int = 48  # 0: no wide-context stage
    object_pool: bool = True

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> DenseHeadConfig:
        d = {"context_k": 0, "object_pool": False, **d}  # configs saved without these stages
        d["encoder"] = DGCNNConfig(
            **{a: tuple(v) if isinstance(v, list) else v for a, v in d["encoder"].items()}
        )
        return cls(**d)


class DenseHead(nn.Module):
    def __init__(self, cfg: DenseHeadConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or DenseHeadConfig()
        self.encoder = DGCNN(cfg.encoder)
        self.action_net = nn.Sequential(nn.Linear(3, 64), nn.LeakyReLU(0.2), nn.Linear(64, cfg.action_dims))
        e = cfg.encoder.emb_dims
        d = e + cfg.action_dims
        if cfg.context_k:
            # EdgeConv split so the wide stage stays cheap: W [f_j, x_j - x_i] = W_f f_j + W_x (x_j - x_i),
            # the first term computed once per point; max over neighbours, then one more layer
            self.context_f = nn.Linear(e, e)
            self.context_x = nn.Linear(3, e, bias=False)
            self.context_out = nn.Sequential(nn.LeakyReLU(0.2), nn.Linear(e, e), nn.LeakyReLU(0.2))
            d += e
        if cfg.object_pool:
            self.pool = nn.Sequential(nn.Linear(e, e), nn.LeakyReLU(0.2))
            d += e
        self.head = nn.Sequential(
            nn.Linear(d, 128),
            nn.LeakyReLU(0.2),
            nn.Linear(128, 64),
            nn.LeakyReLU(0.2),
            nn.Linear(64, 4 + cfg.yaw_bins),
        )

    def forward(self, batch: PlacementBatch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """-> logits (B, Nb), offsets (B, Nb, 3), yaw logits (B, Nb, bins) for the anchor points."""
        a, b = batch.action, batch.anchor
        Na = a.shape[1]
        scene = torch.cat([a, b], 1)
        flag = torch.cat([torch.ones_like(a[..., :1]), torch.zeros_like(b[..., :1])], 1)
        f_all = self.encoder(torch.cat([scene, flag], -1))
        f = f_all[:, Na:]
        g = self.action_net(a - a.mean(1, keepdim=True)).max(1).values
        parts = [f, g.unsqueeze(1).expand(-1, f.shape[1], -1)]
        if self.cfg.context_k:
            _, idx = knn(b, scene, self.cfg.context_k)  # (B, Nb, K) over action + anchor points
            parts.append(self.context_out(self._wide_edge_max(f_all, scene, b, idx)))
        if self.cfg.object_pool:
            parts.append(_segment_max(self.pool(f), batch.anchor_ids))
        out = self.head(torch.cat(parts, -1))
        return out[..., 0], out[..., 1:4], out[..., 4:]

    def _wide_edge_max(
        self, f_all: torch.Tensor, scene: torch.Tensor, b: torch.Tensor, idx: torch.Tensor
    ) -> torch.Tensor:
        """max_j leaky(W_f f_j + W_x (x_j - x_i)) over the neighbours j = idx (B, Nb, K) of each anchor
        point i, computed as leaky(max_j (W_f f_j + W_x x_j) - W_x x_i) (W_x has no bias and leaky is
        increasing), a running max over the K neighbours, so no (B, Nb, K, C) edge tensor is built."""
        h = self.context_f(f_all) + self.context_x(scene)  # (B, N, C)
        C = h.shape[-1]
        m = None
        for j in range(idx.shape[2]):
            g = torch.gather(h, 1, idx[:, :, j : j + 1].expand(-1, -1, C))
            m = g if m is None else torch.maximum(m, g)
        return torch.nn.functional.leaky_relu(m - self.context_x(b), 0.2)

    def _periods(self, order: torch.Tensor) -> torch.Tensor:
        return torch.tensor([yaw_period(int(o)) for o in order], dtype=torch.float32)

    def loss(self, batch: PlacementBatch, gen: torch.Generator | None = None) -> tuple[torch.Tensor, dict]:
        c = self.cfg
        logits, off, yl = self(batch)
        goal_c = batch.goal.mean(1)  # (B, 3)
        d2 = ((batch.anchor - goal_c.unsqueeze(1)) ** 2).sum(-1)
        target = torch.softmax(-d2 / c.sigma**2, -1)
        l_cls = -(target * torch.log_softmax(logits, -1)).sum(-1).mean()
        l_off = (target * ((off - (goal_c.unsqueeze(1) - batch.anchor)) ** 2).sum(-1)).sum(-1).mean()
        yaw = torch.atan2(batch.T_gt[:, 1, 0], batch.T_gt[:, 0, 0])
        period = self._periods(batch.order)
        frac = torch.remainder(yaw, period) / period
        bins = (frac * c.yaw_bins + 0.5).long() % c.yaw_bins  # bin centres at multiples of period/bins
        yce = (
            -torch.log_softmax(yl, -1).gather(-1, bins[:, None, None].expand(-1, yl.shape[1], 1)).squeeze(-1)
        )
        has_yaw = (batch.order != 0).float()
        l_yaw = ((target * yce).sum(-1) * has_yaw).sum() / has_yaw.sum().clamp_min(1)
        total = l_cls + c.w_offset * l_off + c.w_yaw * l_yaw
        return total, {
            "loss": float(total.detach()),
            "cls": float(l_cls.detach()),
            "offset": float(l_off.detach()),
            "yaw_ce": float(l_yaw.detach()),
        }

    @torch.no_grad()
    def sample(
        self,
        batch: PlacementBatch,
        k: int,
        min_segment_mass: float = 0.0,
        radius_scale: float = 0.0,
        table_radius: float = 0.0,
    ) -> dict[str, torch.Tensor]:
        """k placements per element: T (B, k, 4, 4) canonical frame and mode probabilities (B, k).

        Modes are picked greedily by point probability with radius suppression: ``cfg.nms_radius``, or
        ``radius_scale`` times the moved object's xy radius if larger (placements of a 22 cm plate 3 cm
        apart are one placement; a fixed radius puts all k in one corner of the table). With
        ``min_segment_mass`` > 0 (needs ``batch.anchor_ids``), every support segment (an object, the table)
        holding at least that much of the probability first gets its own mode, heaviest first: the softmax
        spreads a segment's mass over its visible points, so a large table or a fully visible plate
        otherwise takes all k picks from a small, half-hidden host that still carries real mass. A pick on
        the table (anchor id -1) also suppresses the table within ``table_radius``: table spots closer
        than an object's spacing are one placement, while a block top beside it stays a mode."""
        c = self.cfg
        logits, off, yl = self(batch)
        prob = torch.softmax(logits, -1)
        B, N = prob.shape
        cur = prob.clone()
        seeds = self._segment_seeds(prob, batch.anchor_ids, min_segment_mass, k)
        a_xy = batch.action[..., :2] - batch.action[..., :2].mean(1, keepdim=True)
        radius = (radius_scale * a_xy.norm(dim=-1).max(-1).values).clamp_min(c.nms_radius)[:, None]  # (B, 1)
        picks, masses = [], []
        for i in range(k):
            j = cur.argmax(-1)
            if seeds is not None and i < seeds.shape[1]:
                seg = seeds[:, i]  # (B,) a segment id to take the mode from, or -100 for none
                inside = batch.anchor_ids == seg[:, None]
                val, jj = cur.masked_fill(~inside, -2.0).max(-1)
                j = torch.where((seg > -100) & (val >= 0), jj, j)
            p = batch.anchor[torch.arange(B), j]
            dist = (batch.anchor - p.unsqueeze(1)).norm(dim=-1)
            near = dist < radius
            if table_radius > 0 and batch.anchor_ids is not None:
                table = batch.anchor_ids == -1
                near |= table[torch.arange(B), j][:, None] & table & (dist < table_radius)
            masses.append((prob * near).sum(-1))
            picks.append(j)
            nxt = cur.masked_fill(near, -1.0)
            exhausted = (nxt < 0).all(-1, keepdim=True)  # fewer than k modes: reuse with decaying score
            cur = torch.where(exhausted, prob * 0.5 ** len(picks), nxt)
        idx = torch.stack(picks, 1)
        mass = torch.stack(masses, 1)
        ar = torch.arange(B)[:, None]
        centre = batch.anchor[ar, idx] + off[ar, idx]  # (B, k, 3)
        period = self._periods(batch.order)[:, None]
        yaw = yl[ar, idx].argmax(-1).float() / c.yaw_bins * period
        yaw = torch.where((batch.order == 0)[:, None], torch.zeros_like(yaw), wrap_angle(yaw, 2 * math.pi))
        R = yaw_matrix(yaw)
        a_c = batch.action.mean(1)[:, None].expand(-1, k, -1)
        t = centre - torch.einsum("bkij,bkj->bki", R, a_c)
        p = mass / mass.sum(-1, keepdim=True).clamp_min(1e-12)
        return {"T": to_transform(R, t), "prob": p, "anchor_index": idx}

    @staticmethod
    def _segment_seeds(
        prob: torch.Tensor, ids: torch.Tensor | None, min_mass: float, k: int
    ) -> torch.Tensor | None:
        """(B, <=k) segment ids with mass >= min_mass, heaviest first; -100 pads."""
        if min_mass <= 0 or ids is None:
            return None
        segs, inv = torch.unique(ids, return_inverse=True)  # shared over the batch
        mass = torch.zeros(prob.shape[0], len(segs), dtype=prob.dtype).scatter_add_(1, inv, prob)  # (B, S)
        mass, order = mass.sort(-1, descending=True)
        chosen = torch.where(mass >= min_mass, segs[order], torch.full_like(order, -100))[:, :k]
        width = int((mass >= min_mass).sum(-1).max())
        return chosen[:, :width] if width else None


def _segment_max(f: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
    """Max of the features (B, N, C) over each point's segment (ids (B, N)), broadcast back to the points."""
    _, inv = torch.unique(ids, return_inverse=True)  # (B, N) -> 0..S-1, shared over the batch
    onehot = torch.nn.functional.one_hot(inv, int(inv.max()) + 1).bool()  # (B, N, S)
    masked = f.unsqueeze(2).masked_fill(~onehot.unsqueeze(-1), float("-inf"))  # (B, N, S, C)
    seg = masked.max(1).values  # (B, S, C); -inf where a segment is absent in that sample
    return gather(seg, inv)
