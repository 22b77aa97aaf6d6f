"""Rotational symmetry about the vertical axis, per object class, for yaw labels and the yaw snap.

order n >= 1: the object looks the same after a yaw of 2*pi/n (cubes: 4; n = 1: no symmetry).
order 0: continuous symmetry (plates, bowls, cups seen as solids of revolution): yaw is irrelevant,
yaw losses and yaw errors are skipped, and the suggesters keep the object's current yaw.

| class pattern                         | order | rotation handling                                   |
|---------------------------------------|-------|-----------------------------------------------------|
| *block*, *cube*                       | 4     | yaw target mod 90 deg; geometric snap to the support |
| plate, bowl, dish, cup, mug, saucer   | 0     | yaw ignored (keep current)                           |
| anything else                         | 1     | full yaw, no snap                                    |
"""

from __future__ import annotations

import math

_CONTINUOUS = ("plate", "bowl", "dish", "cup", "mug", "saucer", "disc")
_FOURFOLD = ("block", "cube")


def symmetry_order(class_name: str) -> int:
    n = class_name.lower()
    if any(p in n for p in _FOURFOLD):
        return 4
    if any(p in n for p in _CONTINUOUS):
        return 0
    return 1


def yaw_period(order: int) -> float:
    """Period of the yaw label (2*pi/order; 2*pi for order 0 or 1, where order 0 ignores yaw)."""
    return 2 * math.pi / order if order >= 1 else 2 * math.pi


def symmetric_yaw_error(delta: float, order: int) -> float:
    """|delta| folded to the symmetry (radians); 0 for continuous symmetry."""
    if order == 0:
        return 0.0
    p = 2 * math.pi / order
    d = (delta + p / 2) % p - p / 2
    return abs(d)
