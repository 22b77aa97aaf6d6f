"""The planner's result: ordered steps, predicted clouds, per-step costs and search statistics.

``Plan.to_json(path)`` writes small JSON (steps, costs, statistics) and, beside it, ``<stem>.npz`` with
the initial cloud and the predicted points after every step; ``Plan.from_json(path)`` reads both back.
A search that finds no goal returns a normal `Plan` with ``found == False`` and its statistics.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from spot_maniskill.cloud import SHELF_ID, TABLE_ID, SegmentedCloud
from spot_maniskill.planners.collision import rests_on
from spot_maniskill.shapes import object_boxes


@dataclass
class PlanStep:
    object_id: int
    object_class: str
    transform: np.ndarray
    """World-frame 4x4 applied to the object's points at this step (left-multiplied)."""
    costs: dict[str, float] = field(default_factory=dict)
    """Raw terms (collision_pick, collision_drop, deviation, p_object, p_placement) and g_step, g, h."""


@dataclass
class SearchStats:
    found: bool = False
    reason: str = ""
    """Why the search stopped: "max_goals", "budget", "time_budget", "open_list_empty", "dead_end",
    "root_is_goal"."""
    expanded: int = 0
    generated: int = 0
    goals_found: int = 0
    duplicates_pruned: int = 0
    stale_skipped: int = 0
    path_length: int = -1
    planning_time: float = 0.0
    timing: dict[str, float] = field(default_factory=dict)
    """Seconds spent in: suggester, object_suggester, deviation, collision, heuristic, reachability, overhead."""
    suggester_calls: int = 0
    deviation_calls: int = 0
    objects_pruned: int = 0
    """Objects skipped at an expansion because the object suggester gave them too little probability."""
    overhang_pruned: int = 0
    """Placements dropped as lowered into, under or over another object (`CollisionConfig.max_overhang`)."""
    host_pruned: int = 0
    """Placements dropped as resting on an object whose class does not accept them (`CollisionConfig.accepts`)."""
    off_centre_pruned: int = 0
    """Placements dropped as resting off their host's footprint or axis (`CollisionConfig.support_tolerance`)."""
    move_cost: float | None = None
    """The measured cost of one move that scaled h (``PlannerConfig.move_cost=None``)."""
    deviations_scored: int = 0
    """Children whose deviation the MDE predicted (lazy scoring leaves most generated children unscored)."""
    rollouts: int = 0
    unreachable_goals: int = 0
    """Goals dropped because an action on their path failed the robot's reachability check."""
    reachability_checks: int = 0


@dataclass
class Plan:
    task: str
    config: str
    steps: list[PlanStep]
    stats: SearchStats
    initial: SegmentedCloud | None = None
    predicted: list[np.ndarray] = field(default_factory=list)
    """Predicted points (N, 3) after each step (object ids/classes as in ``initial``)."""
    cost: float = float("nan")
    score: float = float("nan")
    search_graph: list[Any] = field(default_factory=list, repr=False)
    """The search tree's nodes (for `visualize`); not serialised."""

    @property
    def found(self) -> bool:
        return self.stats.found

    def __len__(self) -> int:
        return len(self.steps)

    def cloud_after(self, step: int) -> SegmentedCloud:
        """Predicted cloud after ``step`` steps (0 = initial)."""
        if self.initial is None:
            raise ValueError("plan has no initial cloud")
        if step == 0:
            return self.initial
        return SegmentedCloud(self.predicted[step - 1], self.initial.object_ids, self.initial.classes)

    def actions(self) -> list[tuple[int, np.ndarray]]:
        return [(s.object_id, s.transform) for s in self.steps]

    # --- words -----------------------------------------------------------------------------------
    def describe(self) -> str:
        if not self.found:
            s = self.stats
            return f"no plan ({s.reason}; {s.expanded} expanded, {s.generated} generated)"
        if not self.steps:
            return "already at a goal: nothing to do"
        lines = [f"step {i + 1}: {self.describe_step(i)}" for i in range(len(self.steps))]
        return "\n".join(lines)

    def describe_step(self, i: int) -> str:
        step = self.steps[i]
        name = f"{step.object_class}#{step.object_id}"
        if self.initial is None:
            return f"move {name}"
        cloud = self.cloud_after(i + 1)
        ids = [q for q in cloud.movable_ids if len(cloud.object_points(q))]
        boxes = object_boxes(cloud, ids)
        j = ids.index(step.object_id)
        host = int(rests_on(boxes[None], j)[0])  # the planner's own rule (class feasibility)
        if host >= 0:
            return f"move {name} onto {cloud.classes[ids[host]]}#{ids[host]}"
        lo, hi = boxes[j]
        c = 0.5 * (lo + hi)
        for sid, word in ((SHELF_ID, "the shelf"), (TABLE_ID, "the table")):
            sp = cloud.object_points(sid)
            if len(sp) and abs(lo[2] - np.percentile(sp[:, 2], 90 if sid == SHELF_ID else 50)) < 0.03:
                return f"move {name} onto {word} at ({c[0]:.3f}, {c[1]:.3f})"
        return f"move {name} to ({c[0]:.3f}, {c[1]:.3f}, {lo[2]:.3f})"

    # --- files -----------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "config": self.config,
            "found": self.found,
            "cost": self.cost,
            "score": self.score,
            "steps": [
                {
                    "object_id": s.object_id,
                    "object_class": s.object_class,
                    "transform": np.asarray(s.transform).tolist(),
                    "costs": {k: float(v) for k, v in s.costs.items()},
                }
                for s in self.steps
            ],
            "stats": asdict(self.stats),
            "description": self.describe(),
        }

    def to_json(self, path: str | Path) -> Path:
        """Write ``path`` (JSON) and ``<stem>.npz`` (clouds) beside it; returns the JSON path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        d = self.to_dict()
        if self.initial is not None:
            npz = path.with_suffix(".npz")
            ids = np.array(sorted(self.initial.classes), dtype=np.int32)
            np.savez_compressed(
                npz,
                points=self.initial.points,
                object_ids=self.initial.object_ids,
                class_ids=ids,
                class_names=np.array([self.initial.classes[int(i)] for i in ids]),
                predicted=np.stack(self.predicted) if self.predicted else np.zeros((0, len(self.initial), 3)),
            )
            d["clouds"] = npz.name
        path.write_text(json.dumps(d, indent=1))
        return path

    @classmethod
    def from_json(cls, path: str | Path) -> Plan:
        path = Path(path)
        d = json.loads(path.read_text())
        steps = [
            PlanStep(s["object_id"], s["object_class"], np.array(s["transform"]), dict(s["costs"]))
            for s in d["steps"]
        ]
        initial, predicted = None, []
        if "clouds" in d:
            with np.load(path.parent / d["clouds"]) as f:
                classes = {int(i): str(n) for i, n in zip(f["class_ids"], f["class_names"], strict=True)}
                initial = SegmentedCloud(f["points"], f["object_ids"], classes)
                predicted = list(f["predicted"])
        stats = SearchStats(**d["stats"])
        return cls(d["task"], d["config"], steps, stats, initial, predicted, d["cost"], d["score"])
