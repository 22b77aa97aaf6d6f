"""Which tableware class may carry which: the table-bussing task's stacking rule, in one place for the
env's scene sampler (`samplers.py`), the geometric oracle and the planner's feasibility check (the
``class_rules`` prior, `CollisionConfig.accepts`). Class names only; no simulator imports.

- a plate accepts a plate (stacked, resting on the lower plate's rim), a bowl or a cup (on its floor);
- a bowl accepts a bowl (nested, resting on the lower bowl's rim), a cup (on its floor) or a plate (lying
  on the bowl's rim like a lid: stable, since the plate's flat foot is wider than the bowl's rim);
- a cup accepts a cup (stacking cups: the upper one rests on the lower one's rim, 4.8 cm up), which only
  the seven-dish variant, with two cups, can use.
"""

from __future__ import annotations

Accepts = frozenset[tuple[str, str]]
"""Allowed (lower class, upper class) pairs."""

ACCEPTS_NO_LID: Accepts = frozenset(
    {
        ("plate", "plate"),
        ("plate", "bowl"),
        ("plate", "cup"),
        ("bowl", "bowl"),
        ("bowl", "cup"),
        ("cup", "cup"),
    }
)
ACCEPTS: Accepts = ACCEPTS_NO_LID | {("bowl", "plate")}
