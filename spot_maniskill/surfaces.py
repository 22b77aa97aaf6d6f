"""Horizontal support surfaces (a shelf board, a table top) estimated from points."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spot_maniskill.cloud import CloudError


@dataclass(frozen=True)
class SupportSurface:
    """A horizontal surface: top height and xy extent (axis-aligned)."""

    z: float
    xy_min: tuple[float, float]
    xy_max: tuple[float, float]

    def contains_xy(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        lo, hi = np.asarray(self.xy_min) + margin, np.asarray(self.xy_max) - margin
        return np.all((xy >= lo) & (xy <= hi), axis=-1)

    def distance_xy(self, xy: np.ndarray) -> np.ndarray:
        """xy distance to the surface rectangle (0 inside)."""
        lo, hi = np.asarray(self.xy_min), np.asarray(self.xy_max)
        d = np.maximum(np.maximum(lo - xy, xy - hi), 0.0)
        return np.linalg.norm(d, axis=-1)

    @property
    def centre_xy(self) -> np.ndarray:
        return 0.5 * (np.asarray(self.xy_min) + np.asarray(self.xy_max))


class HiddenSurfaceError(CloudError):
    """No part of a support surface's interior is visible (objects on it hide all of it)."""


def estimate_support_surface(
    points: np.ndarray, cell: float = 0.01, rim: float = 0.03, bin_size: float = 0.005
) -> SupportSurface:
    """The surface objects rest on, from the points of their support (a shelf board, a tray, a table top).

    A top-down height map keeps the highest point of each ``cell`` × ``cell`` xy cell. Cells within ``rim``
    of the points' footprint (1st-99th xy percentiles) are the outline, where walls, rims, edges and legs
    are, and are left out; the surface height is the most common height among the interior cells (``bin_size``
    histogram, median of the fullest bin). Its extent is the footprint of the points at or above that
    height (1st-99th percentiles): the walls and front face bound it even where objects hide the surface.

    Raises `HiddenSurfaceError` when no interior cell is seen: the objects on the surface hide it, and the
    height is not observable from these points (`SurfaceMemory` keeps an earlier estimate).
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) == 0:
        raise CloudError("no support points to estimate a surface from")
    lo, hi = np.percentile(pts[:, :2], 1, axis=0), np.percentile(pts[:, :2], 99, axis=0)
    cells, inverse = np.unique(np.floor(pts[:, :2] / cell).astype(np.int64), axis=0, return_inverse=True)
    top = np.full(len(cells), -np.inf)
    np.maximum.at(top, inverse.ravel(), pts[:, 2])
    centres = (cells + 0.5) * cell
    interior = np.all((centres > lo + rim) & (centres < hi - rim), axis=1)
    if not interior.any():
        raise HiddenSurfaceError(
            f"no point of the support's interior is visible ({len(pts)} points, none more than {rim} m inside "
            "its outline): the objects on it hide the surface"
        )
    heights = top[interior]
    edges = np.arange(heights.min(), heights.max() + 2 * bin_size, bin_size)
    counts, edges = np.histogram(heights, bins=edges)
    fullest = int(np.argmax(counts))
    z = float(np.median(heights[(heights >= edges[fullest]) & (heights <= edges[fullest + 1])]))
    above = pts[pts[:, 2] >= z - bin_size, :2]
    lo, hi = np.percentile(above, 1, axis=0), np.percentile(above, 99, axis=0)
    return SupportSurface(z, (float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1])))


class SurfaceMemory:
    """The support surface of fixed furniture, estimated from its points and remembered.

    Call it with the support's points (of an observed or predicted cloud): the surface is estimated again
    only when the points change, and when objects hide the whole surface (`HiddenSurfaceError`) the last
    estimate is returned, since the furniture does not move. Raises the error if it has never seen the
    surface.
    """

    def __init__(self, **estimator_kwargs: float):
        self.estimator_kwargs = estimator_kwargs
        self._key: int | None = None
        self._surface: SupportSurface | None = None
        self._seen: SupportSurface | None = None

    def __call__(self, points: np.ndarray) -> SupportSurface:
        pts = np.ascontiguousarray(points)
        key = hash((pts.shape, pts.tobytes()))
        if key != self._key:
            try:
                self._surface = self._seen = estimate_support_surface(pts, **self.estimator_kwargs)
            except HiddenSurfaceError:
                if self._seen is None:
                    raise
                self._surface = self._seen
            self._key = key
        return self._surface
