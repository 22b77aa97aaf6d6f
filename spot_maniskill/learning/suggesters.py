"""Adapters from the learned models to the planner's suggester protocols (`planners/interfaces.py`).

- `LearnedObjectSuggester.object_probabilities(cloud) -> {id: p}`: all objects in one forward pass.
- `LearnedPlacementSuggester.suggest(cloud, object_ids, k, rng) -> [(T (k,4,4), p (k,)), ...]`: all
  requested objects are one batch of the placement model (TAXPose-D-lite or dense head); transforms are
  world frame (new_points = T @ points); p is each sample's mode mass, normalised over its k.
  Post-processing per class (`symmetry.py`): order-0 objects (plates, bowls) keep their yaw, 4-fold
  symmetric ones (blocks) are folded to the smallest equivalent yaw; then the named priors the task
  keeps on: ``yaw_snap`` and ``support_snap`` (`refinement.py`) and the task's own refiners (e.g.
  packing's shelf compaction); an optional yaw clip about the object centroid (SPOT: +-45 deg for blocks).
- `LearnedDeviationEstimator.deviations(cloud, actions) -> (B,)`: all actions in one forward pass.
`learning.loading` builds them from checkpoints.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from spot_maniskill import se3
from spot_maniskill.cloud import SegmentedCloud
from spot_maniskill.learning.modes import ModeSampling
from spot_maniskill.learning.placement import build_batch, to_world
from spot_maniskill.learning.refinement import PlacementRefiner, clip_yaw, fold_yaw, snap_to_support, snap_yaw
from spot_maniskill.shapes import object_corners
from spot_maniskill.symmetry import symmetry_order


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


class LearnedPlacementSuggester:
    """``yaw_snap`` / ``support_snap``: the two generic snap priors; ``refiners``: the task's own
    `PlacementRefiner` priors, applied in order after them; ``modes``: how the dense head picks its k
    modes (`ModeSampling`; TAXPose-D samples its latent its own way and takes None)."""

    def __init__(
        self,
        model,
        yaw_snap: bool = True,
        support_snap: bool = True,
        refiners: Sequence[PlacementRefiner] = (),
        modes: ModeSampling | None = None,
        max_yaw_deg: float | None = None,
    ):
        self.model = model
        self.yaw_snap, self.support_snap, self.refiners = yaw_snap, support_snap, tuple(refiners)
        self.modes = modes or ModeSampling()
        self.max_yaw = None if max_yaw_deg is None else math.radians(max_yaw_deg)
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
            out = self.model.sample(b, k, **self.modes.options())  # only the dense head takes options
        Tw = to_world(out["T"], b.frame)  # (B, k, 4, 4)
        probs = out["prob"].double().numpy()
        need = self.yaw_snap or self.support_snap or self.refiners
        corners = dict(zip(cloud.movable_ids, object_corners(cloud, cloud.movable_ids))) if need else {}
        result = []
        for i, oid in enumerate(object_ids):
            oid = int(oid)
            order = symmetry_order(cloud.classes.get(oid, ""))
            centroid = cloud.object_points(oid).astype(np.float64).mean(0)
            Ts = []
            for T in Tw[i]:
                T = np.array(T, dtype=np.float64)
                if order == 0:  # rotationally symmetric: keep the current yaw
                    T = se3.make_transform(np.eye(3), se3.apply(T, centroid[None])[0] - centroid)
                else:
                    if self.yaw_snap:
                        T = snap_yaw(T, cloud, oid, order)
                    if order >= 2:  # fold to the smallest equivalent yaw (less wrist rotation)
                        T = fold_yaw(T, centroid, order)
                if self.max_yaw is not None:
                    T = clip_yaw(T, centroid, self.max_yaw)
                if self.support_snap:
                    T = snap_to_support(T, cloud, oid, corners, order)
                Ts.append(T)
            Ts, p = np.stack(Ts), probs[i] / max(probs[i].sum(), 1e-12)
            for refiner in self.refiners:
                Ts, p = refiner.refine(cloud, oid, order, Ts, p, corners)
            result.append((Ts, p))
        return result


class LearnedDeviationEstimator:
    def __init__(self, model, scaler=None, seed: int = 0):
        self.model, self.scaler, self.seed = model, scaler, seed
        _fast_cpu()

    def deviations(self, cloud: SegmentedCloud, actions) -> np.ndarray:
        if not actions:
            return np.zeros(0, dtype=np.float64)
        return self.model.predict(cloud, [(int(o), np.asarray(T)) for o, T in actions], seed=self.seed)
