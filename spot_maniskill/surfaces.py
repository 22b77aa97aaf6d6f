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


def estimate_support_surface(
    points: np.ndarray, bin_size: float = 0.005, density: float = 0.5, which: str = "highest"
) -> SupportSurface:
    """The highest (or lowest) dense horizontal layer of ``points`` (e.g. the shelf's points).

    A z histogram with ``bin_size`` bins; bins holding at least ``density`` × the fullest bin are
    dense; contiguous dense bins form a layer. The surface height is the median z of the chosen layer's
    points and its extent their 1st–99th xy percentiles. Vertical walls spread over many bins and so do
    not form layers; a cupboard roof does, so pass ``which="lowest"`` or explicit parameters if the
    highest layer is not the one objects rest on.
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) == 0:
        raise CloudError("no support points to estimate a surface from")
    z = pts[:, 2]
    edges = np.arange(z.min(), z.max() + 2 * bin_size, bin_size)
    counts, edges = np.histogram(z, bins=edges)
    dense = counts >= density * counts.max()
    layers, start = [], None
    for i, d in enumerate(np.append(dense, False)):
        if d and start is None:
            start = i
        elif not d and start is not None:
            layers.append((start, i))
            start = None
    if which not in ("highest", "lowest", "largest"):
        raise ValueError(f"which must be 'highest', 'lowest' or 'largest', got {which!r}")
    if which == "largest":
        # The layer covering the most 1 cm xy cells: a board, not the thin tops of its walls, even when
        # objects on the board hide much of it.
        def cells(layer):
            sel = pts[(z >= edges[layer[0]]) & (z <= edges[layer[1]])]
            return len(np.unique(np.floor(sel[:, :2] / 0.01).astype(np.int64), axis=0))

        a, b = max(layers, key=cells)
    else:
        a, b = layers[-1] if which == "highest" else layers[0]
    sel = pts[(z >= edges[a]) & (z <= edges[b])]
    if which == "largest":
        sel = pts[z >= edges[a] - bin_size]  # extent from everything at or above the board: its front face
        # and walls bound it even where objects hide the board itself
    lo, hi = np.percentile(sel[:, :2], 1, axis=0), np.percentile(sel[:, :2], 99, axis=0)
    z_top = float(np.median(pts[(z >= edges[a]) & (z <= edges[b]), 2]))
    return SupportSurface(z_top, (float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1])))
