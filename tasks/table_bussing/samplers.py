"""Symbolic initial states for table bussing and their optimal plan lengths (exact breadth-first search).

A symbolic state is a set of towers, each a tuple of object ids bottom -> top; a one-object tower stands on
the table. Every object holds at most one object directly on or in it (a tower is a chain), and a pair
(lower, upper) is allowed only if ``(class(lower), class(upper))`` is in ``ACCEPTS``
(`rules.py`: plates and bowls carry plates, bowls and cups, a plate on a bowl lying
on its rim like a lid; a cup carries nothing).

The plate-on-bowl "lid" is what makes 5-step states exist in the one-plate/two-bowl variant (without it its
longest optimal plan is 4); pass ``accepts=rules.ACCEPTS_NO_LID`` to drop it.

One move (one SPOT step) picks the top object of a tower and puts it on the table or on top of another
tower whose top accepts it. The goal is one tower of all objects with the reference plate at the bottom.
Moves are reversible, so a multi-source BFS from the goal states gives every state's optimal plan length.
"""

from __future__ import annotations

from collections import deque
from functools import lru_cache
from itertools import permutations

import numpy as np

from spot_maniskill.tasks.table_bussing.rules import ACCEPTS, Accepts

Towers = frozenset[tuple[int, ...]]


def tower_valid(tower: tuple[int, ...], classes: tuple[str, ...], accepts: Accepts = ACCEPTS) -> bool:
    return all((classes[lo], classes[u]) in accepts for lo, u in zip(tower[:-1], tower[1:]))


def state_valid(state: Towers, classes: tuple[str, ...], accepts: Accepts = ACCEPTS) -> bool:
    return all(tower_valid(t, classes, accepts) for t in state)


def successors(state: Towers, classes: tuple[str, ...], accepts: Accepts = ACCEPTS) -> list[Towers]:
    out = []
    towers = list(state)
    for i, src in enumerate(towers):
        obj, rest = src[-1], src[:-1]
        others = [t for j, t in enumerate(towers) if j != i]
        remaining = others + ([rest] if rest else [])
        if rest:  # onto the table
            out.append(frozenset(remaining + [(obj,)]))
        for j, dst in enumerate(others):
            if (classes[dst[-1]], classes[obj]) in accepts:
                moved = [t for k, t in enumerate(others) if k != j] + [dst + (obj,)]
                out.append(frozenset(moved + ([rest] if rest else [])))
    return out


@lru_cache(maxsize=32)
def all_states(classes: tuple[str, ...], accepts: Accepts = ACCEPTS) -> frozenset[Towers]:
    """Every valid symbolic state of these objects (ids 0..M-1)."""
    n = len(classes)
    states = set()
    for perm in permutations(range(n)):
        for mask in range(2 ** (n - 1)):  # cut points between consecutive objects
            towers, cur = [], [perm[0]]
            for k in range(1, n):
                if mask >> (k - 1) & 1:
                    towers.append(tuple(cur))
                    cur = [perm[k]]
                else:
                    cur.append(perm[k])
            towers.append(tuple(cur))
            state = frozenset(towers)
            if state_valid(state, classes, accepts):
                states.add(state)
    return frozenset(states)


def goal_states(classes: tuple[str, ...], reference: int, accepts: Accepts = ACCEPTS) -> list[Towers]:
    """Single valid towers of all objects with ``reference`` at the bottom."""
    return sorted(
        (s for s in all_states(classes, accepts) if len(s) == 1 and next(iter(s))[0] == reference),
        key=lambda s: sorted(s),
    )


def is_goal(state: Towers, reference: int, n_objects: int) -> bool:
    return len(state) == 1 and len(next(iter(state))) == n_objects and next(iter(state))[0] == reference


@lru_cache(maxsize=32)
def plan_lengths(classes: tuple[str, ...], reference: int, accepts: Accepts = ACCEPTS) -> dict[Towers, int]:
    """Optimal number of moves to a goal, for every valid state."""
    goals = goal_states(classes, reference, accepts)
    if not goals:
        raise ValueError(f"no goal tower exists for classes {classes} with reference {reference}")
    dist = {g: 0 for g in goals}
    queue = deque(goals)
    while queue:
        s = queue.popleft()
        for n in successors(s, classes, accepts):
            if n not in dist:
                dist[n] = dist[s] + 1
                queue.append(n)
    return dist


def sample_state(
    classes: tuple[str, ...],
    reference: int,
    lengths: tuple[int, ...],
    rng: np.random.Generator,
    accepts: Accepts = ACCEPTS,
) -> tuple[Towers, int]:
    """A state drawn uniformly among those whose optimal plan length is in ``lengths``; with its length."""
    dist = plan_lengths(classes, reference, accepts)
    candidates = sorted((s for s, d in dist.items() if d in lengths), key=lambda s: sorted(s))
    if not candidates:
        have = sorted(set(dist.values()))
        raise ValueError(f"no state with optimal plan length in {list(lengths)} (possible: {have})")
    state = candidates[int(rng.integers(len(candidates)))]
    return state, dist[state]


def optimal_plan(
    state: Towers, classes: tuple[str, ...], reference: int, accepts: Accepts = ACCEPTS
) -> list[Towers]:
    """One shortest sequence of states from ``state`` to a goal (inclusive), following decreasing distance."""
    dist = plan_lengths(classes, reference, accepts)
    path = [state]
    while dist[path[-1]] > 0:
        nxt = [n for n in successors(path[-1], classes, accepts) if dist[n] == dist[path[-1]] - 1]
        path.append(min(nxt, key=sorted))
    return path


def disc_centres(
    radii: list[float],
    rng: np.random.Generator,
    x_range: tuple[float, float],
    y_range: tuple[float, float],
    clearance: float,
    max_tries: int = 2000,
    max_restarts: int = 50,
) -> np.ndarray:
    """Centres uniform in the box for discs of the given radii, pairwise ``clearance`` apart (rejection
    sampling, largest disc first, restarting when a disc finds no room); returned in input order."""
    order = np.argsort(-np.asarray(radii), kind="stable")
    for _ in range(max_restarts):
        placed: dict[int, np.ndarray] = {}
        for i in order:
            for _ in range(max_tries):
                c = np.array([rng.uniform(*x_range), rng.uniform(*y_range)])
                if all(np.linalg.norm(c - placed[j]) >= radii[i] + radii[j] + clearance for j in placed):
                    placed[int(i)] = c
                    break
            else:
                break
        if len(placed) == len(radii):
            return np.array([placed[i] for i in range(len(radii))])
    raise RuntimeError(f"could not place discs of radii {radii} in x {x_range}, y {y_range}")
