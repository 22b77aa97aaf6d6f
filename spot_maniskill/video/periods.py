"""Stationary and moving periods of an object from its speed over time, with hysteresis."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PeriodConfig:
    start_speed: float = 0.03
    """m/s above which a stationary object starts moving (for ``start_frames`` frames in a row)."""
    stop_speed: float = 0.01
    """m/s below which a moving object comes to rest (for ``stop_frames`` frames in a row)."""
    start_frames: int = 2
    stop_frames: int = 10
    """At 10 fps, 1 s: longer than the arm's pauses while it carries an object (~0.5 s between the
    executor's transit and its descent to the place), shorter than the rest after a move."""


@dataclass(frozen=True)
class Movement:
    """Frames ``before`` (the last stationary one before it) and ``after`` (the frame at which the next rest
    is confirmed, ``stop_frames`` into it)."""

    before: int
    after: int


def movements(speed: np.ndarray, config: PeriodConfig = PeriodConfig()) -> list[Movement]:
    """Movements in a speed series (T,; m/s, NaN where unknown). Unknown frames neither start nor end a
    movement. A movement still going at the end of the series is not returned (no rest after it)."""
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
                if run >= config.start_frames:
                    moving, run = True, 0
            else:
                run, last_still = 0, t
        else:
            if s < config.stop_speed:
                run += 1
                if run >= config.stop_frames:
                    out.append(Movement(last_still, t))
                    moving, run, last_still = False, 0, t
            else:
                run = 0
    return out
