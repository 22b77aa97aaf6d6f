"""Block stacking's geometry and tolerances, shared by the env (`env.py`) and the planner's goal (`goal.py`)."""

from __future__ import annotations

from dataclasses import dataclass

ENV_ID = "SpotBlockStacking-v1"
GOAL_TYPE = "stack"
"""The ``goal.type`` of a block stacking scene: one stack in ``goal.order``, bottom first."""
BLOCK_COLORS = {
    "red_block": (255 / 255, 87 / 255, 89 / 255, 1.0),
    "green_block": (89 / 255, 161 / 255, 79 / 255, 1.0),
    "blue_block": (78 / 255, 121 / 255, 167 / 255, 1.0),
}


@dataclass(frozen=True)
class BlockStackingConfig:
    block_size: float = 0.05
    stack_order: tuple[str, ...] = ("red_block", "green_block", "blue_block")
    """Goal stack, top -> bottom."""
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
