"""Planner test fixtures: deterministic suggesters; the synthetic clouds live in
`spot_maniskill.planners.synthetic` (re-exported here)."""

from __future__ import annotations

import numpy as np

from spot_maniskill import se3
from spot_maniskill.planners.synthetic import (  # noqa: F401
    BLOCK,
    COLOURS,
    block_scene,
    box_points,
    make_cloud,
    packing_scene,
    scene_of_length,
    shelf_points,
    table_points,
    tableware,
)


class FixedSpotsSuggester:
    """Deterministic fixture: for each object, 'onto the top of every other object' (bbox centre, bbox
    top) then every free table spot of ``spots``; uniform probabilities; no randomness."""

    def __init__(
        self, spots=((-0.15, 0.15), (0.15, -0.15), (0.15, 0.15), (-0.15, -0.15)), stack: bool = True
    ):
        self.spots = [np.array(s, dtype=float) for s in spots]
        self.stack = stack

    def suggest(self, cloud, object_ids, k, rng):
        ids = cloud.movable_ids
        boxes = cloud.object_bounds(ids)
        centres = boxes.mean(axis=1)
        out = []
        for oid in object_ids:
            j = ids.index(oid)
            Ts = []
            others = [q for q in range(len(ids)) if q != j]
            if self.stack:
                for q in others:
                    t = np.r_[centres[q, :2] - centres[j, :2], boxes[q, 1, 2] - boxes[j, 0, 2]]
                    Ts.append(se3.make_transform(translation=t))
            for s in self.spots:
                if all(np.hypot(*(s - centres[q, :2])) > 0.07 for q in range(len(ids))):
                    Ts.append(se3.make_transform(translation=np.r_[s - centres[j, :2], -boxes[j, 0, 2]]))
            Ts = Ts[:k]
            out.append((np.array(Ts).reshape(-1, 4, 4), np.full(len(Ts), 1.0 / max(len(Ts), 1))))
        return out


class SkewedObjectSuggester:
    """Fixture object suggester: p proportional to (id + 1)."""

    def object_probabilities(self, cloud):
        ids = cloud.movable_ids
        w = np.arange(1, len(ids) + 1, dtype=float)
        return dict(zip(ids, w / w.sum(), strict=True))


class HeightDeviation:
    """Fixture deviation estimator: the target height of the moved object's translation (non-zero)."""

    def deviations(self, cloud, actions):
        return np.array([0.1 + abs(T[2, 3]) for _, T in actions])
