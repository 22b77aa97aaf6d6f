"""Where the Panda stands and the pose it observes from, shared by the envs and the executor."""

from __future__ import annotations

import numpy as np

PANDA_BASE = (-0.615, 0.0, 0.0)
"""Standard Panda base position for `TableSceneBuilder`; the table top is the plane z = 0."""

OBSERVE_QPOS = (0.0, -0.6, 0.0, -2.8, 0.0, 2.2, np.pi / 4, 0.04, 0.04)
"""Raised, pulled-back arm pose (TCP near (-0.28, 0, 0.27)) that keeps the hand out of the cameras' view of
the workspace; ManiSkill's rest pose hovers the hand over the objects at z = 0.15 and hides stack tops."""
