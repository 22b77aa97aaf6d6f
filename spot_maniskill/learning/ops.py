"""Pure-PyTorch point-cloud ops: FPS, kNN, ball query, grouping, weighted Procrustes, yaw frames.

All functions are batched over a leading dimension B and take/return torch tensors. Randomness only
through an explicit ``torch.Generator``.
"""

from __future__ import annotations

import math

import numpy as np
import torch


def gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, N, C), idx (B, ...) -> (B, ..., C)."""
    B = x.shape[0]
    flat = idx.reshape(B, -1)
    out = torch.gather(x, 1, flat.unsqueeze(-1).expand(-1, -1, x.shape[-1]))
    return out.reshape(*idx.shape, x.shape[-1])


def farthest_point_sample(
    xyz: torch.Tensor, n: int, generator: torch.Generator | None = None, random_start: bool = True
) -> torch.Tensor:
    """Farthest-point sampling. xyz (B, N, 3) -> indices (B, n) (int64).

    The first index is drawn from ``generator`` when ``random_start`` (else 0). If n >= N the result
    still has n entries (after all points are taken the farthest is a duplicate at distance 0).
    The loop runs in NumPy on one contiguous (B, N) array per coordinate, in place: per step it is a
    few small array operations, where torch's dispatch overhead would cost several times as much.
    """
    B, N, _ = xyz.shape
    if random_start:
        far = torch.randint(0, N, (B,), generator=generator, device=xyz.device).cpu().numpy()
    else:
        far = np.zeros(B, dtype=np.int64)
    x = xyz.detach().cpu().numpy()
    coords = [np.ascontiguousarray(x[..., c]) for c in range(3)]  # (B, N) each: contiguous rows
    idx = np.empty((B, n), dtype=np.int64)
    dist = np.full((B, N), np.inf, dtype=x.dtype)
    d2, term = np.empty_like(dist), np.empty_like(dist)
    ar = np.arange(B)
    for i in range(n):
        idx[:, i] = far
        centre = x[ar, far]  # (B, 3)
        np.square(np.subtract(coords[0], centre[:, :1], out=d2), out=d2)
        for c in (1, 2):
            d2 += np.square(np.subtract(coords[c], centre[:, c : c + 1], out=term), out=term)
        np.minimum(dist, d2, out=dist)
        far = dist.argmax(-1)
    return torch.from_numpy(idx).to(xyz.device)


def knn(query: torch.Tensor, ref: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """k nearest neighbours of each query point in ref: (B, M, 3), (B, N, 3) -> (sq. dist, idx) (B, M, k),
    sorted nearest first."""
    d = torch.cdist(query, ref).pow(2)
    dist, idx = d.topk(min(k, ref.shape[1]), dim=-1, largest=False, sorted=True)
    return dist, idx


def ball_query(query: torch.Tensor, ref: torch.Tensor, radius: float, k: int) -> torch.Tensor:
    """Up to k neighbours within ``radius`` (nearest first), padded by repeating the nearest point.

    (B, M, 3), (B, N, 3) -> idx (B, M, k). A query with no point inside the radius gets its nearest
    point k times (so grouping never reads garbage).
    """
    d = torch.cdist(query, ref).pow(2)
    kk = min(k, ref.shape[1])
    dist, idx = d.topk(kk, dim=-1, largest=False, sorted=True)
    inside = dist <= radius * radius
    idx = torch.where(inside, idx, idx[..., :1].expand_as(idx))
    if kk < k:
        idx = torch.cat([idx, idx[..., :1].expand(*idx.shape[:-1], k - kk)], dim=-1)
    return idx


def group(points: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Alias of `gather` for (B, M, k) neighbourhoods -> (B, M, k, C)."""
    return gather(points, idx)


def weighted_procrustes(
    src: torch.Tensor, dst: torch.Tensor, weights: torch.Tensor | None = None, eps: float = 1e-9
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rigid (R, t) minimising sum_i w_i |R src_i + t - dst_i|^2 (Kabsch with reflection fix).

    src, dst (B, N, 3), weights (B, N) non-negative (normalised here) -> R (B, 3, 3), t (B, 3).
    """
    if weights is None:
        weights = torch.ones(src.shape[:2], dtype=src.dtype, device=src.device)
    w = weights / (weights.sum(-1, keepdim=True) + eps)
    cs = (w.unsqueeze(-1) * src).sum(1)
    cd = (w.unsqueeze(-1) * dst).sum(1)
    s = src - cs.unsqueeze(1)
    d = dst - cd.unsqueeze(1)
    H = torch.einsum("bn,bni,bnj->bij", w, s, d)
    U, _, Vh = torch.linalg.svd(H)
    V = Vh.transpose(-1, -2)
    det = torch.det(V @ U.transpose(-1, -2))
    one = torch.ones_like(det)
    D = torch.diag_embed(torch.stack([one, one, torch.where(det < 0, -one, one)], -1))
    R = V @ D @ U.transpose(-1, -2)
    t = cd - torch.einsum("bij,bj->bi", R, cs)
    return R, t


def weighted_procrustes_yaw(
    src: torch.Tensor, dst: torch.Tensor, weights: torch.Tensor | None = None, eps: float = 1e-9
) -> tuple[torch.Tensor, torch.Tensor]:
    """Like `weighted_procrustes` but with R restricted to rotations about +z (SE(2) + z).

    Closed form: yaw = atan2(sum w (s x d)_z, sum w (s . d)_xy) on centred points; smooth everywhere
    except at an exactly degenerate (all-collinear-with-z) input.
    """
    if weights is None:
        weights = torch.ones(src.shape[:2], dtype=src.dtype, device=src.device)
    w = weights / (weights.sum(-1, keepdim=True) + eps)
    cs = (w.unsqueeze(-1) * src).sum(1)
    cd = (w.unsqueeze(-1) * dst).sum(1)
    s = src - cs.unsqueeze(1)
    d = dst - cd.unsqueeze(1)
    sin = (w * (s[..., 0] * d[..., 1] - s[..., 1] * d[..., 0])).sum(-1)
    cos = (w * (s[..., 0] * d[..., 0] + s[..., 1] * d[..., 1])).sum(-1)
    yaw = torch.atan2(sin, cos + 1e-12)
    R = yaw_matrix(yaw)
    t = cd - torch.einsum("bij,bj->bi", R, cs)
    return R, t


def yaw_matrix(yaw: torch.Tensor) -> torch.Tensor:
    """(...,) -> (..., 3, 3) rotations about z."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    z, o = torch.zeros_like(yaw), torch.ones_like(yaw)
    return torch.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(*yaw.shape, 3, 3)


def to_transform(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3), (..., 3) -> (..., 4, 4)."""
    T = torch.zeros(*R.shape[:-2], 4, 4, dtype=R.dtype, device=R.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def apply_transform(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) on (B, N, 3)."""
    return points @ T[..., :3, :3].transpose(-1, -2) + T[..., None, :3, 3]


def canonical_yaw(points: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """A yaw angle fixed by the cloud's horizontal shape, so that rotating the cloud about z by a
    rotates the result by a (equivariance by construction away from degenerate shapes).

    Principal axis of the weighted xy covariance; its sign is chosen so that the third moment along it
    is positive. points (B, N, 3), weights (B, N) -> yaw (B,).
    """
    if weights is None:
        weights = torch.ones(points.shape[:2], dtype=points.dtype, device=points.device)
    w = weights / (weights.sum(-1, keepdim=True) + 1e-9)
    c = (w.unsqueeze(-1) * points).sum(1, keepdim=True)
    xy = (points - c)[..., :2]
    cov = torch.einsum("bn,bni,bnj->bij", w, xy, xy)
    # principal axis angle of a 2x2 symmetric matrix in closed form (defined mod pi)
    theta = 0.5 * torch.atan2(2 * cov[:, 0, 1], cov[:, 0, 0] - cov[:, 1, 1])
    axis = torch.stack([torch.cos(theta), torch.sin(theta)], -1)
    proj = (xy * axis.unsqueeze(1)).sum(-1)
    m3 = (w * proj**3).sum(-1)
    return torch.where(m3 < 0, theta + math.pi, theta)


def canonical_frame(points: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """World -> canonical 4x4 (B, 4, 4): translate the weighted centroid to the origin, then rotate by
    -canonical_yaw. Only yaw and translation: gravity stays +z."""
    if weights is None:
        weights = torch.ones(points.shape[:2], dtype=points.dtype, device=points.device)
    w = weights / (weights.sum(-1, keepdim=True) + 1e-9)
    c = (w.unsqueeze(-1) * points).sum(1)
    yaw = canonical_yaw(points, weights)
    R = yaw_matrix(-yaw)
    return to_transform(R, -torch.einsum("bij,bj->bi", R, c))


def invert_transform(T: torch.Tensor) -> torch.Tensor:
    R = T[..., :3, :3].transpose(-1, -2)
    return to_transform(R, -torch.einsum("...ij,...j->...i", R, T[..., :3, 3]))


def symmetric_yaw(points_xy: torch.Tensor, order: int, weights: torch.Tensor | None = None) -> torch.Tensor:
    """Orientation (mod 2*pi/order) of a horizontal point set from its order-th angular harmonic.

    points_xy (B, N, 2) already centred -> (B,). Used for the geometric yaw snap of symmetric objects
    (cubes: order 4). Weighted by r^2 so outline corners dominate.
    """
    if weights is None:
        weights = torch.ones(points_xy.shape[:2], dtype=points_xy.dtype, device=points_xy.device)
    phi = torch.atan2(points_xy[..., 1], points_xy[..., 0])
    r2 = (points_xy**2).sum(-1)
    s = (weights * r2 * torch.sin(order * phi)).sum(-1)
    c = (weights * r2 * torch.cos(order * phi)).sum(-1)
    return torch.atan2(s, c) / order


def wrap_angle(a: torch.Tensor, period: float = 2 * math.pi) -> torch.Tensor:
    """Wrap to [-period/2, period/2)."""
    return torch.remainder(a + period / 2, period) - period / 2
