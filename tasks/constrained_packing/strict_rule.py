"""Points2Plans' stricter packing rule on an episode: no block may be placed on the shelf behind (+x, away
from the robot) a block already there with overlapping y extents ("placement location blocked by an
already-placed object"). Judged on the executed steps, replans included, from the clouds observed before
and after each step; the board height comes from the scene (judging, not planning)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from spot_maniskill.cloud import SegmentedCloud

Transition = tuple[SegmentedCloud, SegmentedCloud, int]
"""(cloud before a step, cloud after it, the moved object's id)."""


def blocked_placements(transitions: Sequence[Transition], board_z: float, z_tol: float = 0.01) -> int:
    """How many shelf placements land behind a block already on the shelf, with overlapping y extents."""
    blocked = 0
    for before, after, oid in transitions:
        moved = after.object_points(oid)
        if len(moved) == 0 or abs(moved[:, 2].min() - board_z) > z_tol:
            continue  # not a shelf placement
        for other_id in before.movable_ids:
            other = before.object_points(other_id)
            if other_id == oid or len(other) == 0 or abs(other[:, 2].min() - board_z) > z_tol:
                continue
            in_front = other[:, 0].max() < moved[:, 0].min()
            overlap_y = min(other[:, 1].max(), moved[:, 1].max()) > max(other[:, 1].min(), moved[:, 1].min())
            if in_front and overlap_y:
                blocked += 1
                break
    return blocked


def plan_transitions(plan) -> list[Transition]:
    """A plan's steps with its predicted clouds."""
    clouds = [plan.cloud_after(i) for i in range(len(plan.steps) + 1)]
    return [(clouds[i], clouds[i + 1], s.object_id) for i, s in enumerate(plan.steps)]


def executed_transitions(initial: SegmentedCloud, steps) -> list[Transition]:
    """The steps that were carried out (`StepResult`s with the cloud observed after them), in order."""
    out, before = [], initial
    for step in steps:
        if step.cloud is None:
            continue
        out.append((before, step.cloud, step.object_id))
        before = step.cloud
    return out


def judge_episode(initial: SegmentedCloud, plan, result, scene) -> dict[str, Any]:
    """``strict``: no blocked placement, among the executed steps when ``result`` is given, else among the
    plan's steps; ``blocked_placements``: how many."""
    board_z = float(scene.goal["shelf_height"])
    transitions = (
        executed_transitions(initial, result.steps) if result is not None else plan_transitions(plan)
    )
    n = blocked_placements(transitions, board_z)
    return {"strict": n == 0, "blocked_placements": n}
