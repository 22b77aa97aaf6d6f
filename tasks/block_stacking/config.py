"""Block stacking's geometry and tolerances, shared by the env (`env.py`) and the planner's goal (`goal.py`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

ENV_ID = "SpotBlockStacking-v1"
GOAL_TYPE = "stack"
"""The ``goal.type`` of a block stacking scene: one stack in ``goal.order`` (top first), or several in
``goal.stacks`` (each top first)."""
BLOCK_COLORS = {
    "red_block": (255 / 255, 87 / 255, 89 / 255, 1.0),
    "green_block": (89 / 255, 161 / 255, 79 / 255, 1.0),
    "blue_block": (78 / 255, 121 / 255, 167 / 255, 1.0),
    "yellow_block": (237 / 255, 201 / 255, 72 / 255, 1.0),
    "purple_block": (176 / 255, 122 / 255, 161 / 255, 1.0),
    "orange_block": (242 / 255, 142 / 255, 43 / 255, 1.0),
    "cyan_block": (118 / 255, 183 / 255, 178 / 255, 1.0),
    "pink_block": (255 / 255, 157 / 255, 167 / 255, 1.0),
}
"""The palette, in the order `block_classes` takes it (the first three are SPOT's task)."""
MIN_BLOCKS = 2


def block_classes(num_blocks: int) -> tuple[str, ...]:
    """The first ``num_blocks`` classes of the palette; `ValueError` naming ``num_blocks`` for a count that
    is not an int from `MIN_BLOCKS` to the palette's size."""
    if isinstance(num_blocks, bool) or not isinstance(num_blocks, int):
        raise ValueError(f"num_blocks must be an int, got {num_blocks!r}")
    if not MIN_BLOCKS <= num_blocks <= len(BLOCK_COLORS):
        raise ValueError(
            f"num_blocks must be from {MIN_BLOCKS} to {len(BLOCK_COLORS)} (the palette: "
            f"{', '.join(BLOCK_COLORS)}), got {num_blocks}"
        )
    return tuple(BLOCK_COLORS)[:num_blocks]


def goal_stacks(goal: Mapping[str, Any], default: tuple[tuple[str, ...], ...]) -> tuple[tuple[str, ...], ...]:
    """The goal stacks of a scene's ``goal`` (each top first): ``order`` is one stack, ``stacks`` several;
    neither: ``default``."""
    if "order" in goal and "stacks" in goal:
        raise ValueError("goal has both 'order' (one stack) and 'stacks' (several): give one")
    if "stacks" in goal:
        return tuple(tuple(s) for s in goal["stacks"])
    if "order" in goal:
        return (tuple(goal["order"]),)
    return default


@dataclass(frozen=True)
class BlockStackingConfig:
    block_size: float = 0.05
    stacks: tuple[tuple[str, ...], ...] = (("red_block", "green_block", "blue_block"),)
    """The goal stacks, each top -> bottom."""
    pile_centre: tuple[float, float] = (-0.05, 0.0)
    pile_half_range: float = 0.15
    pile_clearance: float = 0.1
    p_new_pile: float = 0.2
    z_tolerance: float = 0.01
    xy_tolerance: float = 0.015
    demo_p_stack: float = 0.5
    """`sample_demo_move`: chance of a goal on another clear block (when there is one), else a table spot."""
    demo_xy_noise: float = 0.004
    """m, std of a block goal's xy around the target block's."""
    demo_clearance: float = 1.6
    """Block widths between a table goal and every other block."""

    @property
    def blocks(self) -> tuple[str, ...]:
        """Every block of the goal, stack after stack, each top first."""
        return tuple(c for stack in self.stacks for c in stack)
