"""The planner's input: a segmented, partial point cloud in the world frame.

`SegmentedCloud` is pure data (no simulator handles). Ids >= 0 are movable objects; negative ids are
static supports (`TABLE_ID` for the cropped table top, `SHELF_ID` for a shelf), which the planner may
use as context but never moves.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from spot_maniskill import se3

TABLE_ID = -1
SHELF_ID = -2
SUPPORT_CLASSES = {TABLE_ID: "table", SHELF_ID: "shelf"}


class CloudError(ValueError):
    """A point cloud the planner cannot use (empty, NaN, unknown ids, ...)."""


@dataclass(frozen=True)
class SegmentedCloud:
    """xyz (N, 3) float32 in the world frame, per-point object ids (N,), and id -> class name.

    ``classes`` lists every object the scene is known to contain, including ones with no visible
    points (fully occluded); `missing_objects` names those.
    """

    points: np.ndarray
    object_ids: np.ndarray
    classes: dict[int, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        points = np.ascontiguousarray(self.points, dtype=np.float32)
        ids = np.ascontiguousarray(self.object_ids, dtype=np.int32)
        if points.ndim != 2 or points.shape[1] != 3:
            raise CloudError(f"points must have shape (N, 3), got {points.shape}")
        if ids.shape != (points.shape[0],):
            raise CloudError(f"object_ids must have shape ({points.shape[0]},), got {ids.shape}")
        if not np.isfinite(points).all():
            bad = np.unique(ids[~np.isfinite(points).all(axis=1)])
            raise CloudError(f"point cloud has NaN/inf points (object ids {bad.tolist()})")
        classes = {int(k): str(v) for k, v in self.classes.items()}
        for sid, name in SUPPORT_CLASSES.items():
            if np.any(ids == sid):
                classes.setdefault(sid, name)
        unknown = sorted(set(np.unique(ids).tolist()) - set(classes))
        if unknown:
            raise CloudError(f"object ids {unknown} have points but no class name")
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "object_ids", ids)
        object.__setattr__(self, "classes", classes)

    # --- queries ---------------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def movable_ids(self) -> list[int]:
        """Ids of movable objects (>= 0) that have at least one point, sorted."""
        present = np.unique(self.object_ids)
        return [int(i) for i in present if i >= 0]

    @property
    def known_movable_ids(self) -> list[int]:
        """Ids of every movable object named in ``classes``, visible or not."""
        return sorted(i for i in self.classes if i >= 0)

    def missing_objects(self) -> dict[int, str]:
        """Movable objects named in ``classes`` with no points (fully occluded)."""
        visible = set(self.movable_ids)
        return {i: self.classes[i] for i in self.known_movable_ids if i not in visible}

    def mask(self, object_id: int) -> np.ndarray:
        return self.object_ids == object_id

    def object_points(self, object_id: int) -> np.ndarray:
        return self.points[self.object_ids == object_id]

    def object_bounds(self, ids: list[int] | None = None) -> np.ndarray:
        """Axis-aligned bounds (M, 2, 3) = (min xyz, max xyz) of each object in ``ids`` (default:
        `movable_ids`); raises `CloudError` naming any object with no points."""
        ids = self.movable_ids if ids is None else list(ids)
        out = np.empty((len(ids), 2, 3), dtype=np.float64)
        for j, i in enumerate(ids):
            pts = self.points[self.object_ids == i]
            if len(pts) == 0:
                raise CloudError(f"object {self.classes.get(i, '?')}#{i} has no points")
            out[j, 0], out[j, 1] = pts.min(axis=0), pts.max(axis=0)
        return out

    def movable_mask(self) -> np.ndarray:
        return self.object_ids >= 0

    def ids_of_class(self, name: str) -> list[int]:
        return [i for i in self.known_movable_ids if self.classes[i] == name]

    def require_nonempty(self) -> None:
        """Raise a clear error if there is nothing to plan with."""
        if len(self) == 0:
            raise CloudError("point cloud is empty")
        if not self.movable_ids:
            raise CloudError(f"point cloud has no movable-object points (known objects: {self.classes})")

    # --- edits (return new clouds) ---------------------------------------------------------------
    def transform_object(self, object_id: int, T: np.ndarray) -> SegmentedCloud:
        """Apply a world-frame 4x4 to one object's points."""
        points = self.points.copy()
        m = self.object_ids == object_id
        points[m] = se3.apply(T, points[m])
        return SegmentedCloud(points, self.object_ids, self.classes)

    def select(self, keep: np.ndarray) -> SegmentedCloud:
        return SegmentedCloud(self.points[keep], self.object_ids[keep], self.classes)

    def without_supports(self) -> SegmentedCloud:
        return self.select(self.object_ids >= 0)

    def subsample(self, n: int, rng: np.random.Generator) -> SegmentedCloud:
        """At most ``n`` points drawn without replacement."""
        if len(self) <= n:
            return self
        keep = np.sort(rng.choice(len(self), size=n, replace=False))
        return self.select(keep)

    # --- files -----------------------------------------------------------------------------------
    def to_npz(self, path: str | Path) -> None:
        ids = np.array(sorted(self.classes), dtype=np.int32)
        names = np.array([self.classes[int(i)] for i in ids])
        np.savez_compressed(
            path, points=self.points, object_ids=self.object_ids, class_ids=ids, class_names=names
        )

    @classmethod
    def from_npz(cls, path: str | Path) -> SegmentedCloud:
        with np.load(path) as f:
            classes = {int(i): str(n) for i, n in zip(f["class_ids"], f["class_names"])}
            return cls(f["points"], f["object_ids"], classes)

    def summary(self) -> str:
        parts = [f"{self.classes[i]}#{i}: {int(np.sum(self.object_ids == i))}" for i in sorted(self.classes)]
        return f"{len(self)} points (" + ", ".join(parts) + ")"
