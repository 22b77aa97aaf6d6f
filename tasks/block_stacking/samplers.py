"""Initial-state samplers for block stacking: the SPOT paper's pile sampler and a sampler of states with a
requested optimal plan length, both from a symbolic pile model solved exactly by breadth-first search.

A symbolic state is a set of piles, each a tuple of block classes bottom -> top. One action moves the
top block of a pile onto the table or onto another pile, which is what one SPOT step can do.
"""

from __future__ import annotations

from collections import deque
from functools import lru_cache
from itertools import permutations

import numpy as np

Piles = frozenset[tuple[str, ...]]


def goal_piles(stacks: tuple[tuple[str, ...], ...]) -> Piles:
    """The symbolic goal state of goal stacks given top -> bottom."""
    return frozenset(tuple(reversed(stack)) for stack in stacks)


def successors(state: Piles) -> list[Piles]:
    out = []
    piles = list(state)
    for i, src in enumerate(piles):
        block, rest = src[-1], src[:-1]
        others = [p for j, p in enumerate(piles) if j != i]
        base = others + ([rest] if rest else [])
        if rest:  # onto the table (a no-op for a single-block pile)
            out.append(frozenset(base + [(block,)]))
        for j, dst in enumerate(others):
            moved = [p for k, p in enumerate(others) if k != j] + [dst + (block,)]
            out.append(frozenset(moved + ([rest] if rest else [])))
    return out


@lru_cache(maxsize=16)
def plan_lengths(stacks: tuple[tuple[str, ...], ...]) -> dict[Piles, int]:
    """Optimal number of moves to the goal stacks (each top -> bottom), for every symbolic state of their
    blocks (4,051 states for 6 blocks, 37,633 for 7)."""
    # The move graph is symmetric, so BFS from the goal gives distances to it.
    goal = goal_piles(stacks)
    dist = {goal: 0}
    queue = deque([goal])
    while queue:
        s = queue.popleft()
        for n in successors(s):
            if n not in dist:
                dist[n] = dist[s] + 1
                queue.append(n)
    return dist


def all_states(blocks: tuple[str, ...]) -> set[Piles]:
    states = set()
    n = len(blocks)
    for perm in permutations(blocks):
        for mask in range(2 ** (n - 1)):  # cut points between consecutive blocks
            piles, cur = [], [perm[0]]
            for k in range(1, n):
                if mask >> (k - 1) & 1:
                    piles.append(tuple(cur))
                    cur = [perm[k]]
                else:
                    cur.append(perm[k])
            piles.append(tuple(cur))
            states.add(frozenset(piles))
    return states


def sample_piles_paper(blocks: tuple[str, ...], rng: np.random.Generator, p_new_pile: float = 0.2) -> Piles:
    """The paper's rule: blocks in the given order; each after the first starts a new pile w.p. 0.2."""
    piles: list[list[str]] = [[blocks[0]]]
    for b in blocks[1:]:
        if rng.random() < p_new_pile:
            piles.append([b])
        else:
            piles[-1].append(b)
    return frozenset(tuple(p) for p in piles)


def max_plan_length(stacks: tuple[tuple[str, ...], ...]) -> int:
    """The longest optimal plan of any state of these blocks to the goal stacks."""
    return max(plan_lengths(stacks).values())


def sample_piles_with_length(
    stacks: tuple[tuple[str, ...], ...], length: int, rng: np.random.Generator
) -> Piles:
    """A uniformly drawn symbolic state whose optimal plan length to the goal ``stacks`` is ``length``."""
    dist = plan_lengths(stacks)
    candidates = sorted((s for s, d in dist.items() if d == length), key=lambda s: sorted(s))
    if not candidates:
        have = sorted(set(dist.values()))
        raise ValueError(f"no state with optimal plan length {length} (possible: {have})")
    return candidates[int(rng.integers(len(candidates)))]


def pile_centres(
    n: int,
    rng: np.random.Generator,
    centre: tuple[float, float],
    half_range: float = 0.15,
    clearance: float = 0.1,
    max_tries: int = 10_000,
) -> np.ndarray:
    """Pile xy centres uniform in centre +- half_range, each at least ``clearance`` apart in x or in y
    from every earlier pile (the paper's rejection rule)."""
    out: list[np.ndarray] = []
    for _ in range(max_tries):
        if len(out) == n:
            break
        c = np.array(centre) + rng.uniform(-half_range, half_range, size=2)
        if all(abs(c[0] - o[0]) > clearance or abs(c[1] - o[1]) > clearance for o in out):
            out.append(c)
    if len(out) < n:
        raise RuntimeError(f"could not place {n} piles with {clearance} m clearance")
    return np.array(out)
