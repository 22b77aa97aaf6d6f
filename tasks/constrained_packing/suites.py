"""The shipped constrained-packing scenes (``assets/scenes/constrained_packing``) and their writer."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

import spot_maniskill.assets
from spot_maniskill.scene import Scene
from spot_maniskill.tasks.constrained_packing.config import ConstrainedPackingConfig
from spot_maniskill.tasks.constrained_packing.samplers import sample_packing_scene
from spot_maniskill.tasks.constrained_packing.shelf import ShelfConfig

SUITE_DIR = Path(spot_maniskill.assets.__file__).parent / "scenes" / "constrained_packing"
SUITE_SEEDS = (0, 1, 2, 3, 4)
"""Seeds of the benchmark scenes ``000.json``..``004.json`` (the paper: 5 scenes x 100 seeds)."""
GOAL_SEEDS = (100, 101, 102)
"""Seeds of the packed (goal) scenes ``goal_000.json``.. used by the tests."""


def generate_suite(
    out_dir: str | Path = SUITE_DIR,
    seeds: Sequence[int] = SUITE_SEEDS,
    goal_seeds: Sequence[int] = GOAL_SEEDS,
    cfg: ConstrainedPackingConfig | None = None,
    shelf: ShelfConfig | None = None,
) -> list[Path]:
    """Write the benchmark scenes ``NNN.json`` (random, one per seed) and packed ``goal_NNN.json``
    (defaults: the env's default configs; the shipped suite is ``generate_suite()``)."""
    cfg = cfg or ConstrainedPackingConfig()
    shelf = shelf or ShelfConfig()
    out_dir = Path(out_dir)
    paths = []
    for prefix, sampler, seed_list in (("", "random", seeds), ("goal_", "goal", goal_seeds)):
        for k, seed in enumerate(seed_list):
            scene = sample_packing_scene(cfg, shelf, np.random.default_rng(seed), sampler)
            scene = Scene(scene.env_id, scene.objects, scene.goal, {**scene.meta, "seed": int(seed)})
            paths.append(scene.save(out_dir / f"{prefix}{k:03d}.json"))
    return paths
