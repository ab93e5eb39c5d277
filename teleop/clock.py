"""Clocks, injected into the processes' loops.

``realtime`` mode runs on :class:`WallClock`; ``lockstep`` mode has no clock object: the plant's
simulated time travels in the messages and every process uses the ``t_s`` it receives.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """Time in [s] since the clock's epoch, and a way to wait for it."""

    def now_s(self) -> float:
        """Seconds since the epoch."""
        ...

    def sleep_until(self, t_s: float) -> None:
        """Return once ``now_s() >= t_s`` (at once if already past)."""
        ...


class WallClock:
    """Monotonic seconds since construction (or since ``origin_monotonic_s``)."""

    def __init__(self, origin_monotonic_s: float | None = None) -> None:
        self.origin = time.monotonic() if origin_monotonic_s is None else origin_monotonic_s

    def now_s(self) -> float:
        """Seconds since the origin, from ``time.monotonic``."""
        return time.monotonic() - self.origin

    def sleep_until(self, t_s: float) -> None:
        """Sleep until ``t_s``; the last 0.3 ms is spent yielding, for sub-ms accuracy."""
        while True:
            remaining = t_s - self.now_s()
            if remaining <= 0:
                return
            time.sleep(remaining - 3e-4 if remaining > 1e-3 else 0)


def wall_time_s() -> float:
    """Unix wall time, for the ``wall_s`` stamp of messages."""
    return time.time()
