"""Point-set geometry shared by the learning and execution code: the Chamfer distance."""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, DTypeLike
from scipy.spatial import cKDTree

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
    The points are taken in ``dtype``, their nearest neighbours found exactly with a k-d tree (O(M log N),
    not the M x N distance matrix); the result is symmetric in ``a`` and ``b``.

    An empty set raises ValueError: the distance is undefined, and each caller states what an object
    without points means for it.
    """
    if reduction not in ("sum", "mean", "min"):
        raise ValueError(f"reduction must be 'sum', 'mean' or 'min', got {reduction!r}")
    ta, tb = np.asarray(a, dtype=dtype), np.asarray(b, dtype=dtype)
    if ta.ndim != 2 or tb.ndim != 2 or ta.shape[1] != tb.shape[1]:
        raise ValueError(f"chamfer_distance needs (M, D) and (N, D) points, got {ta.shape} and {tb.shape}")
    if len(ta) == 0 or len(tb) == 0:
        raise ValueError("chamfer_distance of an empty point set")
    ab, ba = _directed_mean(ta, tb, squared), _directed_mean(tb, ta, squared)
    if reduction == "sum":
        return ab + ba
    if reduction == "mean":
        return 0.5 * (ab + ba)
    return min(ab, ba)


def _directed_mean(x: np.ndarray, y: np.ndarray, squared: bool) -> float:
    """Mean over ``x`` of the (squared) distance to the nearest point of ``y``."""
    nearest, _ = cKDTree(y).query(x, k=1)
    return float(np.mean(nearest * nearest) if squared else np.mean(nearest))
