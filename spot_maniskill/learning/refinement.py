"""Geometric refinement of learned placements: the support and yaw snaps (named priors
``support_snap`` and ``yaw_snap``), the symmetric yaw fold, and the protocol of task-provided refiners.

The network's translations are good to ~1-3 cm while stacking needs < 1.5 cm, so a placement landing on
an object is snapped to it. Transforms are world frame (``new_points = T @ points``).
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np

from spot_maniskill import se3
from spot_maniskill.cloud import SegmentedCloud
from spot_maniskill.shapes import drop_to_contact, revolved_rest_shift, symmetric_yaw


@runtime_checkable
class PlacementRefiner(Protocol):
    """A task's rewrite of one object's k learned proposals (e.g. packing's shelf compaction)."""

    def refine(
        self,
        cloud: SegmentedCloud,
        object_id: int,
        order: int,
        transforms: np.ndarray,
        probabilities: np.ndarray,
        corners: dict[int, np.ndarray],
    ) -> tuple[np.ndarray, np.ndarray]:
        """(k, 4, 4) transforms and (k,) probabilities in, possibly fewer out; ``order`` is the object's
        rotational symmetry (`symmetry_order`), ``corners`` the oriented-box corners of every object."""
        ...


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
    delta = (symmetric_yaw(best, order) - symmetric_yaw(placed, order) + period / 2) % period - period / 2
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
    they are centred in xy on the top dish of the tower they land over (`_tower_top`) and then dropped onto
    the visible points under them, as a solid of revolution about that dish's axis (`revolved_rest_shift`:
    into the dish; `drop_to_contact` onto the table when no dish is under them), but never below that
    dish's bottom: where its points were hidden when it was seen (a cup stood in it), the drop would
    fall through into the dishes below. ``corners``: oriented-box corners per id."""
    if order == 0:
        centre = se3.apply(T, corners[oid])[:, :2].mean(axis=0)
        host = _tower_top(centre, corners, oid)
        if host is not None:
            T = se3.make_transform(np.eye(3), [*(host[0] - centre), 0.0]) @ T
        pts = se3.apply(T, cloud.object_points(oid).astype(np.float64))
        support = cloud.points[cloud.object_ids != oid]
        if host is None:
            dz = drop_to_contact(pts, support)
        else:
            dz = revolved_rest_shift(pts, support, host[0])
            floor = float(host[1][:, 2].min()) - float(pts[:, 2].min())
            dz = floor if dz is None else max(dz, floor)
        return se3.make_transform(np.eye(3), [0.0, 0.0, dz]) @ T if dz is not None else T
    placed = se3.apply(T, corners[oid])
    bottom, centre = placed[:, 2].min(), placed[:, :2].mean(axis=0)
    shift = np.zeros(3)
    for oxy, oc in _hosts_under(centre, corners, oid):
        if abs(bottom - oc[:, 2].max()) < z_window:
            shift[:2] = oxy - centre
            shift[2] = oc[:, 2].max() - bottom
            return se3.make_transform(np.eye(3), shift) @ T
    support = cloud.points[cloud.object_ids < 0]
    half = 0.5 * float((placed[:, :2].max(axis=0) - placed[:, :2].min(axis=0)).min())
    under = support[np.linalg.norm(support[:, :2] - centre, axis=1) < half]
    under = under[np.abs(under[:, 2] - bottom) < z_window]
    if len(under):
        shift[2] = float(np.median(under[:, 2])) - bottom
    return se3.make_transform(np.eye(3), shift) @ T


def _tower_top(centre: np.ndarray, corners: dict[int, np.ndarray], oid: int):
    """(footprint centre, corners) of the top dish of the tower under ``centre``: the highest host under
    it, then the highest under that host's centre, up the tower (nested dishes are off each other's axes
    by centimetres). Centring on a lower dish would drop the placement through the holes that partial
    clouds leave in the dishes above it, into the tower."""
    host, seen = None, set()
    while True:
        above = [
            h
            for h in _hosts_under(centre, corners, oid)
            if host is None or h[1][:, 2].max() > host[1][:, 2].max()
        ]
        if not above:
            return host
        host = max(above, key=lambda h: h[1][:, 2].max())
        key = tuple(np.round(host[0], 6))
        if key in seen:
            return host
        seen.add(key)
        centre = host[0]


def _hosts_under(centre: np.ndarray, corners: dict[int, np.ndarray], oid: int):
    """The objects whose footprint the placed object's xy ``centre`` lands well inside (within 0.35 of
    their narrower side of their footprint centre): (footprint centre, corners), in ``corners`` order."""
    for other, oc in corners.items():
        ext = oc[:, :2].max(axis=0) - oc[:, :2].min(axis=0)
        oxy = oc[:, :2].mean(axis=0)
        if other != oid and np.linalg.norm(centre - oxy) < 0.35 * float(ext.min()):
            yield oxy, oc


def merge_duplicates(Ts: np.ndarray, p: np.ndarray, tol: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Merge transforms equal to within ``tol`` (first occurrence kept, probabilities summed)."""
    first: dict[tuple, int] = {}
    index, mass = [], []
    for i, T in enumerate(Ts):
        key = tuple(np.round(np.asarray(T)[:3].ravel() / tol).astype(np.int64).tolist())
        if key in first:
            mass[first[key]] += float(p[i])
        else:
            first[key] = len(index)
            index.append(i)
            mass.append(float(p[i]))
    return Ts[index], np.array(mass)
