"""Stationary and moving periods of an object from its speed over time, with hysteresis."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PeriodConfig:
    start_speed: float = 0.03
    """m/s above which a stationary object starts moving (for ``start_s`` in a row)."""
    stop_speed: float = 0.01
    """m/s below which a moving object comes to rest (for ``stop_s`` in a row)."""
    start_s: float = 0.2
    stop_s: float = 1.0
    """Longer than the arm's pauses while it carries an object (~0.5 s between the executor's transit and
    its descent to the place), shorter than the rest after a move."""

    def frames(self, fps: float) -> tuple[int, int]:
        """(start, stop) run lengths in frames at ``fps`` (at least 1 and 2)."""
        return max(1, round(self.start_s * fps)), max(2, round(self.stop_s * fps))


@dataclass(frozen=True)
class Movement:
    """Frames ``before`` (the last one before it slower than ``stop_speed``: the object creeping between the
    two thresholds, lifted slowly or tipped by a neighbour, is already moving) and ``after`` (the frame at
    which the next rest is confirmed, ``stop_s`` into it)."""

    before: int
    after: int


def movements(speed: np.ndarray, fps: float, config: PeriodConfig = PeriodConfig()) -> list[Movement]:
    """Movements in a speed series (T,; m/s at ``fps`` frames a second, NaN where unknown). Unknown frames
    neither start nor end a movement. A movement still going at the end of the series is not returned (no
    rest after it)."""
    start_frames, stop_frames = config.frames(fps)
    out: list[Movement] = []
    moving = False
    run = 0  # consecutive frames satisfying the pending transition
    last_still = 0
    for t, s in enumerate(np.asarray(speed, dtype=np.float64)):
        if np.isnan(s):
            continue
        if not moving:
            if s > config.start_speed:
                run += 1
                if run >= start_frames:
                    moving, run = True, 0
            else:
                run = 0
                if s < config.stop_speed:
                    last_still = t
        else:
            if s < config.stop_speed:
                run += 1
                if run >= stop_frames:
                    out.append(Movement(last_still, t))
                    moving, run, last_still = False, 0, t
            else:
                run = 0
    return out
