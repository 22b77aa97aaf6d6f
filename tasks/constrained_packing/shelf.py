"""An open cubby shelf for the constrained-packing task: one static actor made of boxes.

The shelf is a horizontal board on four legs with a low back wall and two low side walls; it has **no roof**,
so the two static cameras on the +x side see the board and the blocks on it, and the Panda can place blocks
top-down. The open front faces the robot (-x); the back wall is on the far side (+x).

Points2Plans does not publish its cupboard's dimensions: it describes a usable board of roughly 0.3-0.4 m
and object footprints of at most about 0.12 m. This shelf keeps those ratios (four objects, tight enough
that order and placement matter) but is sized for the Panda's 8 cm gripper and ManiSkill's table (robot
base at (-0.615, 0, 0), table top z = 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
from mani_skill.envs.scene import ManiSkillScene
from mani_skill.utils.structs.actor import Actor

from spot_maniskill.scene import SceneObject

SHELF_COLOR = (0.55, 0.45, 0.35, 1.0)
"""Light wood; distinct from the table and the block colours."""


@dataclass(frozen=True)
class ShelfConfig:
    """Shelf geometry (metres, world frame; x points away from the robot, z up, table top z = 0).

    ==========================  ==========  ==================================================================
    quantity                    value       why
    ==========================  ==========  ==================================================================
    board centre (x, y)         (-0.02, 0)  0.595 m from the Panda base; the front edge is 0.515 m and the
                                            back wall's inner face 0.675 m away, within top-down reach, and
                                            the front edge clears the arm's rest pose (TCP at x = -0.28)
    free board depth (x)        0.160       two rows of blocks with their grasp side (4.5-6 cm) along x and
                                            a 2 cm finger gap behind each row (15 mm fingertips)
    free board width (y)        0.180       two blocks side by side (6-8 cm long sides), 8 mm gaps
    free board area             288 cm²     four blocks fill 51 % on average (42-60 %); with the finger and
                                            side clearances they need ~98 % (mean spare 6 mm)
    board top height            0.120       a real shelf (blocks start on the table 12 cm lower), low enough
                                            for a top-down place with the hand at z ~ 0.3 m
    board thickness             0.020
    wall thickness              0.010
    wall height above board     0.030       lower than every block (4-7 cm), so the +x cameras see over the
                                            back wall and the hand (3.7 cm above the TCP) clears the walls
    leg size (square)           0.025       four legs under the outer corners of the board
    ==========================  ==========  ==================================================================

    The "free board" is the rectangle between the back wall, the side walls and the open front edge: blocks
    count as shelved when their whole footprint lies in it. A block centred on the board leaves at most
    (0.16 - 0.045) / 2 = 5.8 cm in front of and behind it and (0.18 - 0.06) / 2 = 6 cm beside it, less than
    any second block plus its clearances, so a careless first placement already makes the packing impossible.
    """

    board_centre_xy: tuple[float, float] = (-0.02, 0.0)
    """Centre of the free board rectangle."""
    board_depth: float = 0.16
    """Free board extent along x (open front edge to the back wall's inner face)."""
    board_width: float = 0.18
    """Free board extent along y (between the side walls' inner faces)."""
    board_top: float = 0.12
    board_thickness: float = 0.02
    wall_thickness: float = 0.01
    wall_height: float = 0.03
    """Wall height above the board top."""
    leg_size: float = 0.025
    color: tuple[float, float, float, float] = SHELF_COLOR

    # --- derived geometry -------------------------------------------------------------------------
    @property
    def board_min_xy(self) -> np.ndarray:
        """(x, y) lower corner of the free board rectangle (front-right as seen from the robot)."""
        return np.array(self.board_centre_xy) - 0.5 * np.array([self.board_depth, self.board_width])

    @property
    def board_max_xy(self) -> np.ndarray:
        """(x, y) upper corner of the free board rectangle (back-left)."""
        return np.array(self.board_centre_xy) + 0.5 * np.array([self.board_depth, self.board_width])

    @property
    def board_area(self) -> float:
        return self.board_depth * self.board_width

    @property
    def outer_min_xy(self) -> np.ndarray:
        """Lower corner of the shelf's footprint (walls included)."""
        return self.board_min_xy - np.array([0.0, self.wall_thickness])

    @property
    def outer_max_xy(self) -> np.ndarray:
        """Upper corner of the shelf's footprint (walls included)."""
        return self.board_max_xy + np.array([self.wall_thickness, self.wall_thickness])

    @property
    def height(self) -> float:
        """Top of the walls above the table."""
        return self.board_top + self.wall_height

    def boxes(self) -> list[ShelfBox]:
        """The shelf's parts as world-frame boxes: board, back wall, two side walls, four legs."""
        lo, hi = self.outer_min_xy, self.outer_max_xy
        centre_xy = 0.5 * (lo + hi)
        outer = hi - lo
        t, h = self.wall_thickness, self.wall_height
        board_z = self.board_top - 0.5 * self.board_thickness
        wall_z = self.board_top + 0.5 * h
        parts = [
            ShelfBox(
                "board", (centre_xy[0], centre_xy[1], board_z), (outer[0], outer[1], self.board_thickness)
            ),
            ShelfBox("back_wall", (hi[0] - 0.5 * t, centre_xy[1], wall_z), (t, outer[1], h)),
            ShelfBox("left_wall", (centre_xy[0], hi[1] - 0.5 * t, wall_z), (outer[0], t, h)),
            ShelfBox("right_wall", (centre_xy[0], lo[1] + 0.5 * t, wall_z), (outer[0], t, h)),
        ]
        leg_h = self.board_top - self.board_thickness
        s = self.leg_size
        for name, fx, fy in (
            ("front_right", 0, 0),
            ("front_left", 0, 1),
            ("back_right", 1, 0),
            ("back_left", 1, 1),
        ):
            x = lo[0] + 0.5 * s if fx == 0 else hi[0] - 0.5 * s
            y = lo[1] + 0.5 * s if fy == 0 else hi[1] - 0.5 * s
            parts.append(ShelfBox(f"leg_{name}", (x, y, 0.5 * leg_h), (s, s, leg_h)))
        return parts


@dataclass(frozen=True)
class ShelfBox:
    """One axis-aligned part of the shelf: world-frame centre and full extents."""

    name: str
    centre: tuple[float, float, float]
    size: tuple[float, float, float]

    def as_scene_object(self) -> SceneObject:
        """The part as a scene object, for `boxes_overlap` against the task's objects."""
        c = tuple(float(v) for v in self.centre)
        return SceneObject(
            -1, f"shelf:{self.name}", tuple(float(v) for v in self.size), (*c, 1.0, 0.0, 0.0, 0.0)
        )


def build_shelf(scene: ManiSkillScene, config: ShelfConfig, name: str = "shelf") -> Actor:
    """Build the shelf as one static actor (collision + visual box per part)."""
    builder = scene.create_actor_builder()
    material = sapien.render.RenderMaterial(base_color=list(config.color))
    for box in config.boxes():
        pose = sapien.Pose(p=list(box.centre))
        half = [0.5 * v for v in box.size]
        builder.add_box_collision(pose=pose, half_size=half)
        builder.add_box_visual(pose=pose, half_size=half, material=material)
    builder.initial_pose = sapien.Pose()
    return builder.build_static(name=name)
