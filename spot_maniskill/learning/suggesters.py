"""Adapters from the learned models to the planner's suggester protocols (`planners/interfaces.py`).

- `LearnedObjectSuggester.object_probabilities(cloud) -> {id: p}`: all objects in one forward pass.
- `LearnedPlacementSuggester.suggest(cloud, object_ids, k, rng) -> [(T (k,4,4), p (k,)), ...]`: all
  requested objects are one batch of the placement model (TAXPose-D-lite or dense head); transforms are
  world frame (new_points = T @ points); p is each sample's mode mass, normalised over its k.
  Post-processing per class (`symmetry.py`): 4-fold symmetric objects (blocks) get a geometric yaw
  snap to the support they land on; order-0 objects (plates, bowls) keep their yaw; an optional yaw
  clip about the object centroid (SPOT: +-45 deg for blocks).
- `LearnedDeviationEstimator.deviations(cloud, actions) -> (B,)`: all actions in one forward pass.
`from_checkpoints(env)` loads all three from ``assets/checkpoints/<env>/`` (errors name the command).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from spot_maniskill import se3
from spot_maniskill.cloud import SegmentedCloud
from spot_maniskill.learning.checkpoints import default_path, load_checkpoint
from spot_maniskill.learning.placement import build_batch, to_world
from spot_maniskill.learning.symmetry import symmetry_order
from spot_maniskill.shapes import object_corners


def _fast_cpu() -> None:
    """Flush subnormal floats to zero: tiny softmax masses otherwise make CPU inference much slower."""
    torch.set_flush_denormal(True)


class LearnedObjectSuggester:
    def __init__(self, model, seed: int = 0):
        self.model, self.seed = model, seed
        _fast_cpu()

    def object_probabilities(self, cloud: SegmentedCloud) -> dict[int, float]:
        if not cloud.movable_ids:
            return {}
        return self.model.probabilities(cloud, seed=self.seed)


def _orientation(points: np.ndarray, order: int) -> float:
    """numpy twin of `ops.symmetric_yaw` for one point set (orientation mod 2*pi/order)."""
    xy = points[:, :2] - points[:, :2].mean(0)
    phi = np.arctan2(xy[:, 1], xy[:, 0])
    r2 = (xy**2).sum(1)
    return float(np.arctan2((r2 * np.sin(order * phi)).sum(), (r2 * np.cos(order * phi)).sum()) / order)


def snap_yaw(
    T: np.ndarray, cloud: SegmentedCloud, object_id: int, order: int, radius: float = 0.04
) -> np.ndarray:
    """Geometric yaw snap: rotate the placed object about its goal centroid so that its orientation
    (mod 2*pi/order) matches that of the object it lands on (nearest in xy within ``radius`` and below
    it). Unchanged for order 0/1 or when it lands on a support (table/shelf)."""
    if order < 2:
        return T
    pts = cloud.object_points(object_id)
    placed = se3.apply(T, pts.astype(np.float64))
    g = placed.mean(0)
    best, best_d = None, radius
    for oid in cloud.movable_ids:
        if oid == object_id:
            continue
        q = cloud.object_points(oid)
        c = q.mean(0)
        d = float(np.linalg.norm(c[:2] - g[:2]))
        if d < best_d and c[2] < g[2]:
            best, best_d = q, d
    if best is None:
        return T
    period = 2 * math.pi / order
    delta = (_orientation(best, order) - _orientation(placed, order) + period / 2) % period - period / 2
    return se3.yaw_about(g, delta) @ T


def fold_yaw(T: np.ndarray, centroid: np.ndarray, order: int) -> np.ndarray:
    """Replace T's yaw by the symmetric equivalent in [-pi/order, pi/order) about the goal centroid."""
    yaw = float(se3.yaw_of(T))
    period = 2 * math.pi / order
    folded = (yaw + period / 2) % period - period / 2
    goal = se3.apply(T, centroid[None])[0]
    return se3.yaw_about(goal, folded - yaw) @ T


def clip_yaw(T: np.ndarray, centroid: np.ndarray, max_yaw: float) -> np.ndarray:
    """Clip the yaw of T expressed about the object's centroid to +-max_yaw (keeps the target centroid)."""
    yaw = float(se3.yaw_of(T))
    if abs(yaw) <= max_yaw:
        return T
    target = se3.apply(T, centroid[None].astype(np.float64))[0]
    new = se3.yaw_about(centroid, float(np.clip(yaw, -max_yaw, max_yaw)))
    new[:3, 3] += target - se3.apply(new, centroid[None].astype(np.float64))[0]
    return new


def snap_to_support(
    T: np.ndarray,
    cloud: SegmentedCloud,
    oid: int,
    corners: dict[int, np.ndarray],
    order: int,
    z_window: float = 0.03,
) -> np.ndarray:
    """Geometric refinement of a learned placement (the network's translations are good to ~1-3 cm,
    stacking needs < 1.5 cm): if the placed object's centre lands over another object's footprint with
    its bottom near that object's top, centre it there in xy and rest it on that top; else, if its bottom
    is near the support points (table, shelf) under it, rest it on them. Dishes (``order`` 0) nest, so
    they are only centred in xy on the dish they land over. ``corners``: oriented-box corners per id."""
    placed = se3.apply(T, corners[oid])
    bottom, centre = placed[:, 2].min(), placed[:, :2].mean(axis=0)
    shift = np.zeros(3)
    for other, oc in corners.items():
        if other == oid:
            continue
        ext = oc[:, :2].max(axis=0) - oc[:, :2].min(axis=0)
        oxy = oc[:, :2].mean(axis=0)
        if np.linalg.norm(centre - oxy) < 0.35 * float(ext.min()) and (
            order == 0 or abs(bottom - oc[:, 2].max()) < z_window
        ):
            shift[:2] = oxy - centre
            if order != 0:
                shift[2] = oc[:, 2].max() - bottom
            return se3.make_transform(np.eye(3), shift) @ T
    if order != 0:
        support = cloud.points[cloud.object_ids < 0]
        half = 0.5 * float((placed[:, :2].max(axis=0) - placed[:, :2].min(axis=0)).min())
        under = support[np.linalg.norm(support[:, :2] - centre, axis=1) < half]
        under = under[np.abs(under[:, 2] - bottom) < z_window]
        if len(under):
            shift[2] = float(np.median(under[:, 2])) - bottom
    return se3.make_transform(np.eye(3), shift) @ T


class LearnedPlacementSuggester:
    def __init__(self, model, snap: bool = True, max_yaw_deg: float | None = None):
        self.model, self.snap, self.max_yaw = (
            model,
            snap,
            None if max_yaw_deg is None else math.radians(max_yaw_deg),
        )
        _fast_cpu()

    def suggest(
        self, cloud: SegmentedCloud, object_ids: list[int], k: int, rng: np.random.Generator
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        if not object_ids:
            return []
        seed = int(rng.integers(2**31))
        nrng, gen = np.random.default_rng(seed), torch.Generator().manual_seed(seed)
        items = [(cloud, int(o), None, None) for o in object_ids]
        cfg = self.model.cfg
        with torch.no_grad():
            b = build_batch(items, cfg.n_action, cfg.n_anchor, nrng, gen, augment=False)
            out = self.model.sample(b, k)
        Tw = to_world(out["T"], b.frame)  # (B, k, 4, 4)
        probs = out["prob"].double().numpy()
        corners = dict(zip(cloud.movable_ids, object_corners(cloud, cloud.movable_ids))) if self.snap else {}
        result = []
        for i, oid in enumerate(object_ids):
            order = symmetry_order(cloud.classes.get(int(oid), ""))
            Ts = []
            for T in Tw[i]:
                T = np.array(T, dtype=np.float64)
                if order == 0:  # rotationally symmetric: keep the current yaw
                    c = cloud.object_points(oid).astype(np.float64).mean(0)
                    g = se3.apply(T, c[None])[0]
                    T = se3.make_transform(np.eye(3), g - c)
                else:
                    if self.snap:
                        T = snap_yaw(T, cloud, oid, order)
                    if order >= 2:  # fold to the smallest equivalent yaw (less wrist rotation)
                        T = fold_yaw(T, cloud.object_points(oid).astype(np.float64).mean(0), order)
                if self.max_yaw is not None:
                    T = clip_yaw(T, cloud.object_points(oid).astype(np.float64).mean(0), self.max_yaw)
                if self.snap:
                    T = snap_to_support(T, cloud, int(oid), corners, order)
                Ts.append(T)
            p = probs[i] / max(probs[i].sum(), 1e-12)
            result.append((np.stack(Ts), p))
        return result


class LearnedDeviationEstimator:
    def __init__(self, model, scaler=None, seed: int = 0):
        self.model, self.scaler, self.seed = model, scaler, seed
        _fast_cpu()

    def deviations(self, cloud: SegmentedCloud, actions) -> np.ndarray:
        if not actions:
            return np.zeros(0, dtype=np.float64)
        return self.model.predict(cloud, [(int(o), np.asarray(T)) for o, T in actions], seed=self.seed)


def from_checkpoints(env: str, placement: str = "dense_head", root: str | Path | None = None):
    """-> (object suggester, placement suggester, deviation estimator) from the env's checkpoints."""

    def path(kind):
        return Path(root) / env / f"{kind}.pt" if root is not None else default_path(env, kind)

    obj, _ = load_checkpoint(path("object_suggester"), "object_suggester", env)
    pl, _ = load_checkpoint(path(placement), placement, env)
    mde, man = load_checkpoint(path("mde"), "mde", env)
    from spot_maniskill.learning.mde import LabelScaler

    scaler = LabelScaler(**man["scaler"]) if man.get("scaler") else None
    return LearnedObjectSuggester(obj), LearnedPlacementSuggester(pl), LearnedDeviationEstimator(mde, scaler)


def _loader(env_id: str, path: Path):
    from spot_maniskill.learning.checkpoints import read_checkpoint

    kind = read_checkpoint(path, None, env_id)["kind"]
    model, manifest = load_checkpoint(path, kind, env_id)
    if kind in ("taxposed", "dense_head"):
        return LearnedPlacementSuggester(model)
    if kind == "object_suggester":
        return LearnedObjectSuggester(model)
    from spot_maniskill.learning.mde import LabelScaler

    return LearnedDeviationEstimator(
        model, LabelScaler(**manifest["scaler"]) if manifest.get("scaler") else None
    )


def register_loaders() -> bool:
    """Register the loaders with `planners.factories` (kinds "placement", "object", "deviation").
    Idempotent; returns False if the planner package is not importable."""
    try:
        from spot_maniskill.planners.factories import register_learned_loader
    except ImportError:
        return False
    for kind in ("placement", "object", "deviation"):
        register_learned_loader(kind, _loader)
    return True


register_loaders()
