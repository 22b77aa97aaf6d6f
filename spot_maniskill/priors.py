"""Named priors: the hand-written rules that shape what SPOT proposes or accepts, beside its learned models.

SPOT's guidance is learned (object suggester, placement suggester, model deviation estimator). Where a
task adds a rule written by hand, it is one of the priors below, listed by the task's definition
(`TaskDefinition.refiners` for rules that rewrite learned placement proposals, `TaskDefinition.feasibility`
for rules that drop proposals during the search). ``--no-prior NAME`` turns one off, ``--learned-only``
all of them, in ``run``, ``plan`` and ``benchmark``.
"""

from __future__ import annotations

from collections.abc import Iterable


class UnknownPriorError(ValueError):
    pass


PRIORS: dict[str, str] = {
    "support_snap": "a learned placement landing on an object or surface is centred on it and rested on its "
    "top (blocks), or centred on the top dish of the tower below and dropped, as a solid of revolution about "
    "that dish's axis, onto the visible points under it, never below that dish's bottom (dishes)",
    "yaw_snap": "a 4-fold symmetric object (a cube) placed on another is turned to match the yaw of the one "
    "below",
    "shelf_compaction": "a block placement over the shelf board is turned to the board axes and pushed back "
    "and sideways against the walls or shelved blocks with the fingers' gaps (a hand-written packer)",
    "class_rules": "a placement resting on a dish whose class does not accept it is dropped (a cup carries "
    "nothing)",
    "centred_support": "a placement resting on a dish off the dish's axis is dropped",
    "top_down": "a placement lowered into or under an object standing higher, or down over a smaller one standing on its host (a bowl around a cup), is dropped",
}
"""Prior name -> what it does."""


def disabled_priors(no_prior: Iterable[str] = (), learned_only: bool = False) -> frozenset[str]:
    """The set of priors turned off by ``--no-prior`` names and ``--learned-only``; unknown names raise."""
    names = frozenset(no_prior)
    unknown = sorted(names - PRIORS.keys())
    if unknown:
        raise UnknownPriorError(f"unknown prior {unknown[0]!r}; known: {', '.join(sorted(PRIORS))}")
    return frozenset(PRIORS) if learned_only else names


def add_prior_arguments(parser) -> None:
    """``--no-prior NAME`` (repeatable) and ``--learned-only`` on an argparse parser."""
    parser.add_argument(
        "--no-prior",
        action="append",
        default=[],
        metavar="NAME",
        help=f"turn off a hand-written task prior (repeatable): {', '.join(PRIORS)}",
    )
    parser.add_argument(
        "--learned-only", action="store_true", help="turn off every task prior: learned guidance alone"
    )
