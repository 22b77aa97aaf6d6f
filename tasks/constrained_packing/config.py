"""Constrained packing's blocks, board clearances and tolerances, shared by the env (`env.py`), the
planner's goal (`goal.py`) and the board packer (`packing.py`)."""

from __future__ import annotations

from dataclasses import dataclass

ENV_ID = "SpotConstrainedPacking-v1"
BLOCK_CLASS = "block"
GOAL_TYPE = "shelve_all"
"""The ``goal.type`` of a packing scene: every block on the shelf board."""


@dataclass(frozen=True)
class BoardGaps:
    """The clearances `packing.board_spot` keeps around a footprint on the shelf board (metres).

    A block goes on the board with its grasp side (the shorter horizontal side, closed on by the fingers)
    along the board's depth axis x, so the 15 mm fingertips need ``finger_gap`` in front of and behind it
    (to the back wall and to the blocks behind and in front) and its sides only ``side_gap`` (to the side
    walls and the blocks beside it).
    """

    finger_gap: float = 0.02
    side_gap: float = 0.008
    edge_margin: float = 0.005
    """Distance kept from an open board edge (the front) when the block is pushed against it."""
    edge_tolerance: float = 0.004
    """How far a footprint may overhang an open edge; negative: how far inside the edge it must stay."""
    gap_scales: tuple[float, ...] = (1.0,)
    """When no spot keeps the gaps, they are scaled by the next of these."""
    tie: float = 0.001
    """Spots this close to the backmost one count as equally far back (then the wall and the side pick)."""


@dataclass(frozen=True)
class PackingLayoutConfig:
    """Clearances of the scene sampler's back-to-front row packing (`packing.pack_rows`) and of the
    demonstrations' packed board moves (`packing.packed_board_spot`).

    Every block is shelved with its grasp side along x, so the fingers need room only in front of and
    behind it: a Panda fingertip is 15 mm thick, hence the 2 cm ``finger_gap`` behind each row (to the back
    wall, and between the rows). Along y the blocks only need placement tolerance. Release such a block by
    opening the gripper a few mm, not fully.
    """

    finger_gap: float = 0.02
    side_gap: float = 0.008
    front_margin: float = 0.005
    """Distance every footprint keeps from the board's open front edge."""
    row_size: int = 2
    height_allowance: float = 0.01
    """Rows are preferably ordered short (back) to tall (front), within this: a hand placing a front-row
    block reaches over the back row, so the back row should not be taller."""

    @property
    def gaps(self) -> BoardGaps:
        """These clearances as `BoardGaps`: the front edge open, each footprint ``front_margin`` inside it."""
        return BoardGaps(
            self.finger_gap, self.side_gap, edge_margin=self.front_margin, edge_tolerance=-self.front_margin
        )


@dataclass(frozen=True)
class ConstrainedPackingConfig:
    """Blocks, their table spawn region, validation limits and success tolerances (metres, radians).

    Sizes are per block axis; footprints 6-8 x 4.5-6 cm and heights 4-7 cm suit the Panda's 8 cm gripper
    (grasp side <= 6 cm) and, with `ShelfConfig`'s 16 x 18 cm board, 94 % of size draws pack (the rest are
    redrawn) at a mean footprint fill of 51 % (42-60 %).
    """

    n_blocks: int = 4
    size_x_range: tuple[float, float] = (0.06, 0.08)
    """Block extent along its own x (usually the long side)."""
    size_y_range: tuple[float, float] = (0.045, 0.06)
    """Block extent along its own y (usually the grasp side)."""
    size_z_range: tuple[float, float] = (0.04, 0.07)
    min_size: float = 0.03
    """Smallest extent `validate_scene` accepts (fingertips are 18 mm tall)."""
    max_size: float = 0.09
    """Largest extent `validate_scene` accepts."""
    max_grasp_width: float = 0.07
    """The shorter horizontal side must fit the 8 cm gripper with 1 cm margin."""
    table_x_range: tuple[float, float] = (-0.22, 0.04)
    table_abs_y_range: tuple[float, float] = (0.22, 0.33)
    """Blocks start beside the shelf (either side), far enough from it for the hand."""
    table_clearance: float = 0.02
    """Minimum gap between the bounding circles of two blocks on the table."""
    max_size_tries: int = 1000
    max_pose_tries: int = 2000
    z_tolerance: float = 0.01
    """A block rests on a surface when its lowest corner is within this of the surface height."""
    xy_tolerance: float = 0.01
    """How far a shelved block's footprint may stick out of the free board rectangle; only matters at the
    open front edge (walls bound the rest). Motion-planned places land ~6 mm towards the robot (measured)."""
    plan_xy_tolerance: float = 0.005
    """The planner's goal allows half that overhang, leaving the rest for where the executor lands."""
    stack_overlap: float = 0.005
    """Minimum xy overlap of two footprints for one block to count as resting on the other."""
    static_lin_thresh: float = 1e-2
    static_ang_thresh: float = 0.5
    layout: PackingLayoutConfig = PackingLayoutConfig()
    demo_shelf_prob: float = 0.6
    """Demonstrations (`sample_demo_move`): how often a move goes onto the board (else onto the table)."""
    demo_packed_prob: float = 0.6
    """Of the board moves, how often the block is packed (`packing.packed_board_spot`: pushed back against
    the wall or the blocks already there, as a person tidying a shelf does) rather than dropped anywhere free.
    Random board spots leave room for a fourth block < 1 % of the time, so without packed moves the
    demonstrations would hardly ever show a block going onto a partly filled board."""
