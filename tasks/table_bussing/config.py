"""Table bussing's variants and tolerances, shared by the env (`env.py`) and the planner's goal (`goal.py`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

ENV_ID = "SpotTableBussing-v1"
VARIANTS: dict[str, tuple[str, ...]] = {
    "two_plates": ("plate", "plate", "bowl", "cup"),
    "two_bowls": ("plate", "bowl", "bowl", "cup"),
    "seven_dishes": ("plate", "plate", "plate", "bowl", "bowl", "cup", "cup"),
}
"""Object classes of each variant in id order: the paper's two real-world versions, and a larger set."""
SAMPLERS = ("random", "plan_length")
PLAN_LENGTHS: dict[str, tuple[int, ...]] = {
    "two_plates": (2, 3, 4, 5),
    "two_bowls": (2, 3, 4, 5),
    "seven_dishes": tuple(range(2, 13)),
}
"""Optimal plan lengths the samplers offer per variant (seven dishes: 2 up to its longest, 12; the four-dish
sets also have two 6-step states each, not offered)."""
GOAL_TYPE = "stack_on_reference"


@dataclass(frozen=True)
class TableBussingConfig:
    xy_tolerance: dict[str, float] = field(default_factory=lambda: {"plate": 0.06, "bowl": 0.06, "cup": 0.09})
    """Max xy distance of an object's bbox centre from the reference plate's (SPOT's real-world thresholds)."""
    z_tolerance: float = 0.003
    """An object counts as on the reference if its foot is at most this far below the reference's floor top."""
    table_tolerance: float = 0.01
    """The reference plate's foot must be within this of the table top."""
    cloud_table_margin: float = 0.005
    """The planner's goal test allows this much more: it reads the reference's lowest *visible* point,
    which lies above its hidden foot."""
    spawn_x: tuple[float, float] = (-0.25, 0.15)
    spawn_y: tuple[float, float] = (-0.25, 0.25)
    """Box for tower axes (world frame; the robot base is at x = -0.615)."""
    spawn_clearance: float = 0.01
    """Gap between the rims of neighbouring towers."""
    rest_gap: float = 0.0005
    """Objects are placed this far above their computed rest height (per level)."""
    random_lengths: tuple[int, ...] | None = None
    """Optimal plan lengths the default sampler draws from (uniformly over states); None: the variant's
    `PLAN_LENGTHS`."""
    overlap_slack: float = 0.002
    upright_tolerance: float = np.deg2rad(10.0)
    """Tilt below which the column model is used for overlaps and support checks."""
    float_tolerance: float = 0.01
    """A scene object whose foot is this far above its support is rejected as floating."""
    static_lin_thresh: float = 5e-2
    """m/s. A plate resting on a bowl's rim with something on it holds its pose to 0.07 mm but its speed
    oscillates up to 38 mm/s, so the blocks' 1 cm/s would make success flicker."""
    static_ang_thresh: float = 0.5
    contact_offset: float = 0.0075
    """m. PhysX's contact offset per shape (ManiSkill's default is 2 cm). Two shapes generate contacts once their
    offsets overlap, so from 1.25 cm up a finger descending 1.4 cm inside a cup's 4 mm lip, touching nothing,
    kicks the cup sideways and tilts it; at 1 cm and below that contact does not arise. At 5 mm a seven-high
    tower of dishes no longer comes to rest (its top cup rocks), so the offset sits between the two."""
    park_spacing: float = 0.25
    """Build-time (pre-reset) positions: a row at y = park_y spaced this far apart."""
    park_y: float = 1.0
