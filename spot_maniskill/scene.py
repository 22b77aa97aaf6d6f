"""JSON scene files: the objects of one episode (ids, classes, sizes, 7-D poses) and its goal.

A scene is what `env.reset(options={"scene": ...})` accepts (a `Scene`, a dict, or a path), what the
samplers write, and what a benchmark suite is made of. Format (version 1)::

    {"format": "spot-maniskill-scene/1", "env_id": "SpotBlockStacking-v1",
     "objects": [{"id": 0, "class": "red_block", "size": [0.05, 0.05, 0.05],
                  "pose": [x, y, z, qw, qx, qy, qz]}, ...],
     "goal": {...task specific...}, "meta": {"sampler": "piles", "seed": 3, ...}}

``size`` is the object's full bounding-box extent in its own frame (metres); poses are world-frame
with wxyz quaternions. Validation against a task (known classes, overlaps) is the env's job; this
module checks structure only, and every failure is a `SceneError` naming the problem.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

FORMAT = "spot-maniskill-scene/1"


class SceneError(ValueError):
    """A scene file that cannot be used; the message names the file and the problem."""


@dataclass(frozen=True)
class SceneObject:
    id: int
    cls: str
    size: tuple[float, float, float]
    pose: tuple[float, float, float, float, float, float, float]

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "class": self.cls,
            "size": [round(v, 6) for v in self.size],
            "pose": [round(v, 6) for v in self.pose],
        }


@dataclass(frozen=True)
class Scene:
    env_id: str
    objects: tuple[SceneObject, ...]
    goal: dict[str, Any] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "env_id": self.env_id,
            "objects": [o.to_dict() for o in self.objects],
            "goal": self.goal,
            "meta": self.meta,
        }

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=1) + "\n")
        return path

    @property
    def classes(self) -> dict[int, str]:
        return {o.id: o.cls for o in self.objects}

    def geometry_key(self) -> tuple:
        """What fixes the built actors (classes and sizes); poses and goal excluded."""
        return tuple((o.id, o.cls, tuple(round(s, 5) for s in o.size)) for o in self.objects)

    @classmethod
    def from_dict(cls, data: Any, source: str = "scene") -> Scene:
        def fail(msg: str) -> SceneError:
            return SceneError(f"{source}: {msg}")

        if not isinstance(data, dict):
            raise fail(f"expected a JSON object, got {type(data).__name__}")
        if data.get("format", FORMAT) != FORMAT:
            raise fail(f"unsupported format {data.get('format')!r} (expected {FORMAT!r})")
        for key in ("env_id", "objects"):
            if key not in data:
                raise fail(f"missing key {key!r}")
        if not isinstance(data["env_id"], str):
            raise fail("'env_id' must be a string")
        if not isinstance(data["objects"], list) or not data["objects"]:
            raise fail("'objects' must be a non-empty list")
        objects = []
        for i, o in enumerate(data["objects"]):
            where = f"objects[{i}]"
            if not isinstance(o, dict):
                raise fail(f"{where} must be an object")
            for key in ("id", "class", "size", "pose"):
                if key not in o:
                    raise fail(f"{where} is missing {key!r}")
            if not isinstance(o["id"], int) or o["id"] < 0:
                raise fail(f"{where}.id must be a non-negative integer, got {o['id']!r}")
            if not isinstance(o["class"], str) or not o["class"]:
                raise fail(f"{where}.class must be a non-empty string")
            size = _numbers(o["size"], 3, f"{where}.size", fail)
            if min(size) <= 0:
                raise fail(f"{where}.size must be positive, got {list(size)}")
            pose = _numbers(o["pose"], 7, f"{where}.pose", fail)
            qn = math.sqrt(sum(v * v for v in pose[3:]))
            if abs(qn - 1.0) > 1e-3:
                raise fail(f"{where}.pose quaternion (wxyz) must have unit norm, got norm {qn:.4f}")
            pose = pose[:3] + tuple(v / qn for v in pose[3:])
            objects.append(SceneObject(o["id"], o["class"], size, pose))
        ids = [o.id for o in objects]
        if len(set(ids)) != len(ids):
            raise fail(f"duplicate object ids {sorted(i for i in set(ids) if ids.count(i) > 1)}")
        goal = data.get("goal", {})
        meta = data.get("meta", {})
        if not isinstance(goal, dict) or not isinstance(meta, dict):
            raise fail("'goal' and 'meta' must be JSON objects")
        return cls(data["env_id"], tuple(sorted(objects, key=lambda o: o.id)), goal, meta)

    @classmethod
    def load(cls, path: str | Path) -> Scene:
        path = Path(path)
        if not path.is_file():
            raise SceneError(f"{path}: no such scene file")
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise SceneError(f"{path}: not valid JSON ({e})") from e
        return cls.from_dict(data, source=str(path))


def _numbers(value: Any, n: int, where: str, fail) -> tuple[float, ...]:
    if not isinstance(value, list | tuple) or len(value) != n:
        raise fail(f"{where} must be a list of {n} numbers, got {value!r}")
    if not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value):
        raise fail(f"{where} must contain finite numbers, got {value!r}")
    return tuple(float(v) for v in value)


def as_scene(value: Scene | dict | str | Path) -> Scene:
    """Accept a Scene, a dict, or a path to a JSON file."""
    if isinstance(value, Scene):
        return value
    if isinstance(value, dict):
        return Scene.from_dict(value)
    if isinstance(value, str | Path):
        return Scene.load(value)
    raise SceneError(f"cannot read a scene from {type(value).__name__}")
