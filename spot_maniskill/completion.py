"""The task completion rate of an episode, as the SPOT paper reports it beside success.

An env that can say how many moves of an optimal plan separate its current state from the goal
(``moves_to_goal(env_index) -> int | None``, e.g. block stacking's, read from the simulator poses) gets a
`TaskCompletion`: the most moves of progress reached during the episode over the moves the initial state
needed. It judges an episode and is never shown to a planner or policy.
"""

from __future__ import annotations


class TaskCompletion:
    """Progress of one episode in optimal-plan moves, sampled whenever `update` is called."""

    def __init__(self, env) -> None:
        self._moves_to_goal = env.unwrapped.moves_to_goal
        self.required = self._moves_to_goal()
        if self.required is None:
            raise ValueError(
                "the initial state has no symbolic state (a block is neither on the table nor on one)"
            )
        self.best = 0

    @classmethod
    def of(cls, env) -> TaskCompletion | None:
        """A tracker for ``env`` from its current state, or None when the env cannot measure progress."""
        return cls(env) if hasattr(env.unwrapped, "moves_to_goal") else None

    def update(self, *_) -> None:
        """Read the state now (usable as an ``after_step`` callback: its arguments are ignored)."""
        left = self._moves_to_goal()
        if left is not None:
            self.best = max(self.best, self.required - left)

    @property
    def rate(self) -> float:
        """Moves of progress over moves required (1.0 for an episode that starts at the goal)."""
        return self.best / self.required if self.required else 1.0
