"""TAXPose-D-lite: TAXPose-D reduced to CPU size, the alternative placement suggester.

Mechanisms kept from TAXPose-D (ICRA'24, as SPOT configures it):
- discrete latent z = (action point i, anchor point j); decoder conditioning `pos_delta_l2norm` (one
  distance-to-z channel) with `taxpose_centering z` (each cloud centred on its chosen point);
- decoder: two DGCNNs (action, anchor), cross-attention both ways whose head-averaged weights are the
  soft correspondences, residual + weight head, dual-flow weighted SVD -> rigid transform;
- posterior q(z|Y) on the demo's goal configuration (a DGCNN on the joint cloud with an is-action flag,
  the flag SPOT dropped), hard Gumbel-softmax straight-through in training;
- prior p(z|X) from the observation (two DGCNNs + cross-attention), fitted to the *detached*
  posterior by a Jensen-Shannon divergence (no KL to a fixed prior, as in SPOT's config);
- inference: prior once, k latents by diversity rescoring that SUPPRESSES points near earlier picks
  (log-space: log p += log(max(eps, d^2 / d_max^2)), the paper's rule; or hard radius NMS), all k
  decoded as one batch, probability = prior mode mass within `mode_radius` of the anchor pick
  (renormalised over the k), or SPOT's per-point product (`probability="spot"`) for parity.

Lite changes: 128 action / 384 anchor points, widths 32-32-64-128 -> 128, k = 16, 4 heads, one block;
mean-reduced losses, grad clip 1, AdamW + cosine LR; yaw-only augmentation and (default) a yaw-only
Procrustes (SE(2)+z output). Rotation: the point losses are taken against the nearest symmetric copy
of the goal (cubes: 4 copies, 90 deg; plates/bowls: 36 copies ~ continuous; see `symmetry.py`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import torch
import torch.nn.functional as Fn
from torch import nn

from spot_maniskill.learning.dgcnn import DGCNN, DGCNNConfig
from spot_maniskill.learning.ops import (
    apply_transform,
    to_transform,
    weighted_procrustes,
    weighted_procrustes_yaw,
)
from spot_maniskill.learning.placement import PlacementBatch, symmetric_targets


@dataclass
class TAXPoseDConfig:
    n_action: int = 128
    n_anchor: int = 384
    decoder: DGCNNConfig = field(default_factory=lambda: DGCNNConfig(in_dim=4))
    prior: DGCNNConfig = field(
        default_factory=lambda: DGCNNConfig(in_dim=3, widths=(32, 32, 64, 64), emb_dims=64)
    )
    posterior: DGCNNConfig = field(
        default_factory=lambda: DGCNNConfig(in_dim=4, widths=(32, 32, 64, 64), emb_dims=64)
    )
    heads: int = 4
    ff: int = 256
    pose_fit: str = "yaw"  # "yaw" (SE(2)+z) or "se3"
    dual_flow: bool = True
    # loss weights (mean-reduced losses, metre units)
    w_displace: float = 10.0
    w_flow: float = 10.0
    w_consistency: float = 1.0
    w_prior: float = 0.1
    gumbel_tau: float = 1.0
    # inference
    rescoring: str = "log"  # "log" | "nms" | "spot" | "topk"
    rescore_eps: float = 1e-4
    mode_radius: float = 0.03
    probability: str = "mode"  # "mode" (mode mass) | "spot" (per-point product)
    action_latent: str = "argmax"  # "argmax" | "rescore"

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TAXPoseDConfig:
        d = dict(d)
        for k in ("decoder", "prior", "posterior"):
            d[k] = DGCNNConfig(**{a: tuple(v) if isinstance(v, list) else v for a, v in d[k].items()})
        return cls(**d)


class CrossBlock(nn.Module):
    """Queries of one object attend to the other object: returns features and head-averaged weights."""

    def __init__(self, d: int, heads: int, ff: int):
        super().__init__()
        self.nq, self.nk = nn.LayerNorm(d), nn.LayerNorm(d)
        self.attn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.nf = nn.LayerNorm(d)
        self.ff = nn.Sequential(nn.Linear(d, ff), nn.GELU(), nn.Linear(ff, d))

    def forward(self, q: torch.Tensor, kv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        k = self.nk(kv)
        h, w = self.attn(self.nq(q), k, k, need_weights=True, average_attn_weights=True)
        x = q + h
        return x + self.ff(self.nf(x)), w


def _head(d: int, out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(d, d // 2),
        nn.LeakyReLU(0.2),
        nn.Linear(d // 2, d // 4),
        nn.LeakyReLU(0.2),
        nn.Linear(d // 4, out),
    )


def js_divergence(logits_p: torch.Tensor, logits_q: torch.Tensor) -> torch.Tensor:
    """Mean over the batch of JS(softmax p || softmax q) along the last dim."""
    lp, lq = Fn.log_softmax(logits_p, -1), Fn.log_softmax(logits_q, -1)
    m = torch.logsumexp(torch.stack([lp, lq]), 0) - np.log(2.0)
    kl_pm = (lp.exp() * (lp - m)).sum(-1)
    kl_qm = (lq.exp() * (lq - m)).sum(-1)
    return (0.5 * (kl_pm + kl_qm)).mean()


class TAXPoseD(nn.Module):
    def __init__(self, cfg: TAXPoseDConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or TAXPoseDConfig()
        d = cfg.decoder.emb_dims
        self.emb_a, self.emb_b = DGCNN(cfg.decoder), DGCNN(cfg.decoder)
        self.x_ab, self.x_ba = CrossBlock(d, cfg.heads, cfg.ff), CrossBlock(d, cfg.heads, cfg.ff)
        self.res_a, self.res_b = _head(d, 4), _head(d, 4)
        dp = cfg.prior.emb_dims
        self.pri_a, self.pri_b = DGCNN(cfg.prior), DGCNN(cfg.prior)
        self.pri_x_ab, self.pri_x_ba = CrossBlock(dp, cfg.heads, 2 * dp), CrossBlock(dp, cfg.heads, 2 * dp)
        self.pri_head_a, self.pri_head_b = _head(dp, 1), _head(dp, 1)
        self.post = DGCNN(cfg.posterior)
        self.post_head = _head(cfg.posterior.emb_dims, 1)

    # --- latent distributions --------------------------------------------------------------------
    def prior_logits(self, action: torch.Tensor, anchor: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        fa = self.pri_a(action - action.mean(1, keepdim=True))
        fb = self.pri_b(anchor - anchor.mean(1, keepdim=True))
        ha, _ = self.pri_x_ab(fa, fb)
        hb, _ = self.pri_x_ba(fb, fa)
        return self.pri_head_a(ha).squeeze(-1), self.pri_head_b(hb).squeeze(-1)

    def posterior_logits(self, goal: torch.Tensor, anchor: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        joint = torch.cat([goal, anchor], 1)
        joint = joint - joint.mean(1, keepdim=True)
        flag = torch.cat([torch.ones_like(goal[..., :1]), torch.zeros_like(anchor[..., :1])], 1)
        lg = self.post_head(self.post(torch.cat([joint, flag], -1))).squeeze(-1)
        return lg[:, : goal.shape[1]], lg[:, goal.shape[1] :]

    # --- decoder ---------------------------------------------------------------------------------
    def decode(self, action, anchor, za, zb) -> dict[str, torch.Tensor]:
        """action (B, Na, 3), anchor (B, Nb, 3), za (B, Na), zb (B, Nb) one-hot (or soft) latents."""
        pa = (za.unsqueeze(-1) * action).sum(1, keepdim=True)
        pb = (zb.unsqueeze(-1) * anchor).sum(1, keepdim=True)
        ca, cb = action - pa, anchor - pb
        fa = self.emb_a(torch.cat([ca, ca.norm(dim=-1, keepdim=True)], -1))
        fb = self.emb_b(torch.cat([cb, cb.norm(dim=-1, keepdim=True)], -1))
        ha, w_ab = self.x_ab(fa, fb)
        hb, w_ba = self.x_ba(fb, fa)
        ra, rb = self.res_a(ha), self.res_b(hb)
        flow_a = w_ab @ anchor - action + ra[..., :3]  # action point -> its place at the goal
        if self.cfg.dual_flow:
            flow_b = w_ba @ action - anchor + rb[..., :3]  # anchor point -> its partner on the action
            src = torch.cat([action, anchor + flow_b], 1)
            dst = torch.cat([action + flow_a, anchor], 1)
            logit_w = torch.cat([ra[..., 3], rb[..., 3]], 1)
        else:
            src, dst, logit_w = action, action + flow_a, ra[..., 3]
        w = torch.softmax(logit_w, -1)
        fit = weighted_procrustes_yaw if self.cfg.pose_fit == "yaw" else weighted_procrustes
        R, t = fit(src, dst, w)
        return {"T": to_transform(R, t), "flow_a": flow_a}

    # --- training --------------------------------------------------------------------------------
    def loss(self, batch: PlacementBatch, gen: torch.Generator | None = None) -> tuple[torch.Tensor, dict]:
        c = self.cfg
        qa, qb = self.posterior_logits(batch.goal, batch.anchor)
        za = _gumbel_hard(qa, c.gumbel_tau, gen)
        zb = _gumbel_hard(qb, c.gumbel_tau, gen)
        out = self.decode(batch.action, batch.anchor, za, zb)
        pred = apply_transform(out["T"], batch.action)
        targets = symmetric_targets(batch.goal, batch.order)  # (B, S, N, 3)
        err = ((pred.unsqueeze(1) - targets) ** 2).sum(-1).mean(-1)  # (B, S)
        best = err.detach().argmin(1)
        tgt = targets[torch.arange(len(best)), best]
        l_disp = err.gather(1, best[:, None]).mean()
        l_flow = ((out["flow_a"] - (tgt - batch.action)) ** 2).sum(-1).mean()
        l_cons = ((out["flow_a"] - (pred - batch.action).detach()) ** 2).sum(-1).mean()
        pa, pb = self.prior_logits(batch.action, batch.anchor)
        l_prior = js_divergence(pa, qa.detach()) + js_divergence(pb, qb.detach())
        total = c.w_displace * l_disp + c.w_flow * l_flow + c.w_consistency * l_cons + c.w_prior * l_prior
        with torch.no_grad():
            terr = (pred.mean(1) - tgt.mean(1)).norm(dim=-1).mean()
        stats = {
            "loss": float(total.detach()),
            "displace": float(l_disp.detach()),
            "flow": float(l_flow.detach()),
            "prior_js": float(l_prior.detach()),
            "centre_err_posterior": float(terr),
        }
        return total, stats

    # --- inference -------------------------------------------------------------------------------
    @torch.no_grad()
    def sample(self, batch: PlacementBatch, k: int) -> dict[str, torch.Tensor]:
        """k placements per batch element: T (B, k, 4, 4) canonical frame, prob (B, k)."""
        c = self.cfg
        la, lb = self.prior_logits(batch.action, batch.anchor)
        B, Na, Nb = la.shape[0], la.shape[1], lb.shape[1]
        jb, mass_b = select_latents(lb, batch.anchor, k, c.rescoring, c.rescore_eps, c.mode_radius)
        if c.action_latent == "argmax":
            ja = la.argmax(-1, keepdim=True).expand(-1, k)
        else:
            ja, _ = select_latents(la, batch.action, k, c.rescoring, c.rescore_eps, c.mode_radius)
        za = Fn.one_hot(ja, Na).float().reshape(B * k, Na)
        zb = Fn.one_hot(jb, Nb).float().reshape(B * k, Nb)
        act = batch.action.repeat_interleave(k, 0)
        anc = batch.anchor.repeat_interleave(k, 0)
        T = self.decode(act, anc, za, zb)["T"].reshape(B, k, 4, 4)
        if c.probability == "spot":
            p = torch.softmax(la, -1).gather(1, ja) * torch.softmax(lb, -1).gather(1, jb)
        else:
            p = mass_b
        p = p / p.sum(-1, keepdim=True).clamp_min(1e-12)
        return {"T": T, "prob": p, "anchor_index": jb, "action_index": ja}


def _gumbel_hard(logits: torch.Tensor, tau: float, gen: torch.Generator | None) -> torch.Tensor:
    u = torch.rand(logits.shape, generator=gen).clamp(1e-9, 1 - 1e-9)
    y = torch.softmax((logits - torch.log(-torch.log(u))) / tau, -1)
    hard = Fn.one_hot(y.argmax(-1), logits.shape[-1]).to(y.dtype)
    return hard - y.detach() + y


def select_latents(
    logits: torch.Tensor, points: torch.Tensor, k: int, method: str, eps: float, radius: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pick k point indices per batch element with diversity rescoring.

    log:  log p_{i+1} = log p_i + log(max(eps, d^2 / d_max^2))  (suppresses points near earlier picks)
    nms:  hard suppression within ``radius`` (falls back to log rescoring once everything is suppressed)
    spot: SPOT's code rule on (logit + 0.05) * clamp(k d / d_max, 0.1/k, 1) -- only for ablation parity;
          it can *promote* negative logits
    topk: plain top-k (no diversity)
    Returns (idx (B, k), mode mass (B, k) = softmax mass within ``radius`` of each pick).
    """
    B, N = logits.shape
    prob = torch.softmax(logits, -1)
    cur = torch.log_softmax(logits, -1).clone()
    raw = logits + 0.05
    picks = []
    if method == "topk":
        idx = logits.topk(min(k, N), -1).indices
        if idx.shape[1] < k:
            idx = torch.cat([idx, idx[:, :1].expand(-1, k - idx.shape[1])], 1)
    else:
        for _ in range(k):
            src = raw if method == "spot" else cur
            j = src.argmax(-1)
            picks.append(j)
            d = (points - points[torch.arange(B), j].unsqueeze(1)).norm(dim=-1)
            dmax = d.max(-1, keepdim=True).values.clamp_min(1e-9)
            if method == "spot":
                raw = raw * torch.clamp(k * d / dmax, 0.1 / k, 1.0)
            elif method == "nms":
                supp = cur.masked_fill(d < radius, float("-inf"))
                soft = cur + torch.log(torch.clamp((d / dmax) ** 2, min=eps))
                cur = torch.where(torch.isinf(supp).all(-1, keepdim=True), soft, supp)
            else:
                cur = cur + torch.log(torch.clamp((d / dmax) ** 2, min=eps))
        idx = torch.stack(picks, 1)
    chosen = torch.gather(points, 1, idx.unsqueeze(-1).expand(-1, -1, 3))  # (B, k, 3)
    near = (torch.cdist(chosen, points) < radius).float()  # (B, k, N)
    mass = (near * prob.unsqueeze(1)).sum(-1)
    return idx, mass
