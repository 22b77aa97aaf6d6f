"""Shared input pipeline of the placement models (TAXPose-D-lite and the dense head).

Frames: every sample is moved into a *canonical frame* F (world -> canonical, yaw + translation only,
gravity kept): origin at the centroid of the anchor's movable-object points, x axis along their
principal horizontal axis (sign fixed by the third moment; `ops.canonical_frame`). Both models work in
that frame and map their transforms back with T_world = F^-1 T F, so a yaw/planar motion of the whole
scene moves the output with it by construction (away from degenerate, symmetric layouts).

Training augmentation (yaw about gravity + planar translation): the action object's *start* pose gets
a random yaw about its centroid and a planar shift (the goal is unchanged, so T_gt changes), and the
whole scene gets a random yaw + planar shift (which the canonical frame mostly undoes; it exercises
the frame's sign ambiguity), plus Gaussian noise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from spot_maniskill import se3
from spot_maniskill.cloud import SegmentedCloud
from spot_maniskill.learning.data import Transition, fixed_size_indices
from spot_maniskill.learning.ops import (
    apply_transform,
    canonical_frame,
    farthest_point_sample,
    invert_transform,
)
from spot_maniskill.symmetry import symmetry_order


@dataclass
class PlacementBatch:
    action: torch.Tensor  # (B, Na, 3) canonical frame, current (start) pose
    anchor: torch.Tensor  # (B, Nb, 3) canonical frame
    anchor_is_object: torch.Tensor  # (B, Nb) bool: movable-object (not support) points
    frame: torch.Tensor  # (B, 4, 4) world -> canonical
    order: torch.Tensor  # (B,) symmetry order of the action object's class
    anchor_ids: torch.Tensor | None = None  # (B, Nb) int64 segment ids (>= 0 objects, -1 table, -2 shelf)
    goal: torch.Tensor | None = None  # (B, Na, 3) action points at the goal (exact correspondences)
    T_gt: torch.Tensor | None = None  # (B, 4, 4) canonical-frame transform start -> goal
    goal_candidates: list[np.ndarray] | None = None  # per sample (G, 3) canonical, for metrics


def _subsample(points: np.ndarray, n: int, rng: np.random.Generator, cap: int) -> np.ndarray:
    """Fixed count ``cap`` (random), FPS to n later in torch."""
    return points[fixed_size_indices(len(points), max(cap, n), rng)]


def _fps_batch(x: torch.Tensor, n: int, gen: torch.Generator) -> torch.Tensor:
    idx = farthest_point_sample(x, n, generator=gen)
    return idx


def build_batch(
    items: Sequence[tuple[SegmentedCloud, int, np.ndarray | None, np.ndarray | None]],
    n_action: int,
    n_anchor: int,
    rng: np.random.Generator,
    gen: torch.Generator,
    augment: bool = False,
    translation_aug: float = 0.2,
    noise: float = 0.001,
) -> PlacementBatch:
    """items: (cloud, moved object id, world transform T or None, goal candidates (G,3) world or None)."""
    acts, ancs, goals, frames_aug, cands, orders = [], [], [], [], [], []
    for cloud, oid, T, gc in items:
        a = _subsample(cloud.object_points(oid).astype(np.float64), n_action, rng, 2 * n_action)
        rest = cloud.object_ids != oid
        b_all = cloud.points[rest].astype(np.float64)
        b_ids = cloud.object_ids[rest]
        bi = fixed_size_indices(len(b_all), 2 * n_anchor, rng)
        b, bid = b_all[bi], b_ids[bi]
        g = se3.apply(T, a) if T is not None else None
        G = np.eye(4)
        if augment:
            c = a.mean(0)
            start = se3.yaw_about(
                c, rng.uniform(-np.pi, np.pi), [*rng.uniform(-translation_aug, translation_aug, 2), 0]
            )
            a = se3.apply(start, a)
            G = se3.yaw_about(np.zeros(3), rng.uniform(-np.pi, np.pi), [*rng.uniform(-0.3, 0.3, 2), 0])
            a, b = se3.apply(G, a), se3.apply(G, b)
            g = se3.apply(G, g)
            a = a + rng.normal(0, noise, a.shape)
            b = b + rng.normal(0, noise, b.shape)
        acts.append(a)
        ancs.append(np.concatenate([b, bid[:, None].astype(np.float64)], -1))
        goals.append(g)
        frames_aug.append(G)
        cands.append(None if gc is None else se3.apply(G, np.asarray(gc, dtype=np.float64)))
        orders.append(symmetry_order(cloud.classes.get(oid, "")))
    A = torch.tensor(np.stack(acts), dtype=torch.float32)
    Bf = torch.tensor(np.stack(ancs), dtype=torch.float32)
    ia = _fps_batch(A, n_action, gen)
    ib = _fps_batch(Bf[..., :3], n_anchor, gen)
    A = torch.gather(A, 1, ia.unsqueeze(-1).expand(-1, -1, 3))
    Bf = torch.gather(Bf, 1, ib.unsqueeze(-1).expand(-1, -1, 4))
    B, ids = Bf[..., :3], Bf[..., 3].round().long()
    is_obj = ids >= 0
    w = torch.where(is_obj.any(1, keepdim=True), is_obj.float(), torch.ones_like(is_obj, dtype=torch.float32))
    F = canonical_frame(B, w)
    out = PlacementBatch(
        apply_transform(F, A), apply_transform(F, B), is_obj, F, torch.tensor(orders), anchor_ids=ids
    )
    if goals[0] is not None:
        Gt = torch.tensor(np.stack(goals), dtype=torch.float32)
        Gt = torch.gather(Gt, 1, ia.unsqueeze(-1).expand(-1, -1, 3))
        out.goal = apply_transform(F, Gt)
        out.T_gt = _fit_exact(out.action, out.goal)
    Fn = F.double().numpy()
    out.goal_candidates = [None if c is None else se3.apply(Fn[i], c) for i, c in enumerate(cands)]
    # remember the augmentation so metrics can be read in world coordinates if needed
    out.frame = F @ torch.tensor(np.stack(frames_aug), dtype=torch.float32)
    return out


def _fit_exact(src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    from spot_maniskill.learning.ops import to_transform, weighted_procrustes

    R, t = weighted_procrustes(src.double(), dst.double())
    return to_transform(R, t).float()


def transitions_to_items(ts: Sequence[Transition]):
    return [(t.before, t.moved_id, t.transform, t.goal_candidates) for t in ts]


def to_world(T_canon: torch.Tensor, frame: torch.Tensor) -> np.ndarray:
    """Canonical-frame transforms (B, k, 4, 4) or (B, 4, 4) -> world, with frame (B, 4, 4)."""
    F = frame.double()
    Fi = invert_transform(F)
    if T_canon.dim() == 4:
        return (Fi[:, None] @ T_canon.double() @ F[:, None]).numpy()
    return (Fi @ T_canon.double() @ F).numpy()


def symmetric_targets(goal: torch.Tensor, order: torch.Tensor, continuous_steps: int = 36) -> torch.Tensor:
    """All symmetric versions of the goal points (rotations about the goal centroid's vertical axis):
    (B, N, 3), (B,) -> (B, S, N, 3) with S = max order; lower orders repeat their first copy."""
    orders = torch.where(order == 0, torch.full_like(order, continuous_steps), order.clamp(min=1))
    S = int(orders.max())
    c = goal.mean(1, keepdim=True)
    out = []
    for s in range(S):
        ang = 2 * np.pi * s / orders.double()
        ang = torch.where(torch.tensor(s) < orders, ang, torch.zeros_like(ang)).float()
        cs, sn = torch.cos(ang)[:, None], torch.sin(ang)[:, None]
        p = goal - c
        x = cs * p[..., 0] - sn * p[..., 1]
        y = sn * p[..., 0] + cs * p[..., 1]
        out.append(torch.stack([x, y, p[..., 2]], -1) + c)
    return torch.stack(out, 1)
