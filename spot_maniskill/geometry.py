"""Point-set geometry shared by the learning and execution code: the Chamfer distance."""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from numpy.typing import ArrayLike, DTypeLike

Reduction = Literal["sum", "mean", "min"]


def chamfer_distance(
    a: ArrayLike,
    b: ArrayLike,
    *,
    squared: bool = True,
    reduction: Reduction = "sum",
    dtype: DTypeLike = np.float64,
) -> float:
    """Chamfer distance between point sets ``a`` (M, D) and ``b`` (N, D), M, N >= 1.

    Each direction is the mean over a set's points of the distance to the nearest point of the other set:
    squared Euclidean distances with ``squared=True`` (pytorch3d's ``chamfer_distance``), Euclidean ones
    otherwise. ``reduction`` combines the two directed means: ``"sum"`` (pytorch3d's convention),
    ``"mean"`` (their average) or ``"min"`` (the smaller one: it stays small when two views of an object
    only differ by occlusion, points hidden or revealed on one side, but not when the object moved).
    The distances are computed in ``dtype`` from coordinate differences (``torch.cdist`` without its matrix
    product, which loses the small distances of nearly equal sets to cancellation), once for both
    directions, ``_CHUNK`` rows at a time; the result is symmetric in ``a`` and ``b``.

    An empty set raises ValueError: the distance is undefined, and each caller states what an object
    without points means for it.
    """
    if reduction not in ("sum", "mean", "min"):
        raise ValueError(f"reduction must be 'sum', 'mean' or 'min', got {reduction!r}")
    ta = torch.as_tensor(np.asarray(a, dtype=dtype))
    tb = torch.as_tensor(np.asarray(b, dtype=dtype))
    if ta.ndim != 2 or tb.ndim != 2 or ta.shape[1] != tb.shape[1]:
        raise ValueError(f"chamfer_distance needs (M, D) and (N, D) points, got {ta.shape} and {tb.shape}")
    if len(ta) == 0 or len(tb) == 0:
        raise ValueError("chamfer_distance of an empty point set")
    to_b, to_a = _nearest_distances(ta, tb)
    if squared:
        to_b, to_a = to_b * to_b, to_a * to_a
    ab, ba = float(to_b.mean()), float(to_a.mean())
    if reduction == "sum":
        return ab + ba
    if reduction == "mean":
        return 0.5 * (ab + ba)
    return min(ab, ba)


_CHUNK = 2048
"""Rows of the distance matrix held at once (2048 x 10k points: 80 MB in float32)."""


def _nearest_distances(x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Distance from each point of ``x`` to its nearest in ``y``, and from each of ``y`` to its nearest in ``x``."""
    to_y = []
    to_x = torch.full((len(y),), torch.inf, dtype=y.dtype)
    for start in range(0, len(x), _CHUNK):
        d = torch.cdist(x[start : start + _CHUNK], y, compute_mode="donot_use_mm_for_euclid_dist")
        to_y.append(d.min(dim=1).values)
        to_x = torch.minimum(to_x, d.min(dim=0).values)
    return torch.cat(to_y), to_x
