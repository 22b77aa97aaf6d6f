"""Batched suggester protocols the planner talks to, plus the trivial ones used by ablations.

One call covers a whole expansion: the object suggester scores every movable object of a node, the
placement suggester proposes ``k`` transforms for several objects at once, and the deviation
estimator scores every child of the node. Transforms are world-frame 4x4s applied to the object's
points by left multiplication (``new_points = T @ points``).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from spot_maniskill.cloud import SegmentedCloud

Action = tuple[int, np.ndarray]
"""(object id, world-frame 4x4 applied to that object's points)."""

Suggestions = tuple[np.ndarray, np.ndarray]
"""(T (k, 4, 4), p (k,)) for one object; p is normalised over its k suggestions (as SPOT's original code normalises them)."""


@runtime_checkable
class ObjectSuggester(Protocol):
    def object_probabilities(self, cloud: SegmentedCloud) -> dict[int, float]:
        """Probability of moving each movable object next, for all of ``cloud.movable_ids`` in one call."""
        ...


@runtime_checkable
class PlacementSuggester(Protocol):
    def suggest(
        self, cloud: SegmentedCloud, object_ids: list[int], k: int, rng: np.random.Generator
    ) -> list[Suggestions]:
        """For each id in ``object_ids`` (same order), up to ``k`` transforms and their probabilities."""
        ...


@runtime_checkable
class DeviationEstimator(Protocol):
    def deviations(self, cloud: SegmentedCloud, actions: list[Action]) -> np.ndarray:
        """Predicted execution deviation (B,) of each action applied to ``cloud`` (all children at once)."""
        ...


@runtime_checkable
class StepReachability(Protocol):
    def reachable(self, cloud: SegmentedCloud, object_id: int, T: np.ndarray) -> bool:
        """Whether the robot can carry out the action (``object_id``, ``T``) from ``cloud`` (a node's
        predicted cloud): some grasp of the object and its place pose have collision-free joint solutions."""
        ...


class UniformObjectSuggester:
    """p(x | o) = 1/M over visible movable objects (the paper's no-object-suggester ablation)."""

    def object_probabilities(self, cloud: SegmentedCloud) -> dict[int, float]:
        ids = cloud.movable_ids
        return {i: 1.0 / len(ids) for i in ids} if ids else {}


class ZeroDeviation:
    """C_d = 0 for every action (no MDE)."""

    def deviations(self, cloud: SegmentedCloud, actions: list[Action]) -> np.ndarray:
        return np.zeros(len(actions), dtype=np.float64)


def normalise_probabilities(p: np.ndarray) -> np.ndarray:
    """Renormalise non-negative scores to sum to 1 (uniform if they are all zero)."""
    p = np.clip(np.asarray(p, dtype=np.float64), 0.0, None)
    s = p.sum()
    return p / s if s > 0 else np.full(p.shape, 1.0 / max(len(p), 1))
