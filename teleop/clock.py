"""Clocks, injected into every loop: no loop reads the wall clock itself.

Two modes of running (:class:`ClockMode`): ``realtime`` loops run on a :class:`WallClock`;
``lockstep`` loops are driven by the plant's ticks (simulated time travels in the messages) and
use their clock only for stamps and wall-clock timeouts. The in-process run uses a
:class:`SimClock`, whose time is whatever the driver sets, so that no wall time reaches a
message and a run is deterministic to the bit.
"""

from __future__ import annotations

import enum
import time
from typing import Protocol

DEFAULT_RATE_HZ = 100.0
"""The command rate of the paper's experiments, in [Hz]: the controller's, the plant's state rate
and the lockstep tick rate all default to it."""

TIME_TOL_S = 1e-9
"""Two instants closer than this are the same one, in [s]: the float rounding of tick times
(k / rate, k / rate + D̂) and of the waits computed from them."""


class ClockMode(enum.StrEnum):
    """How a run's processes keep time."""

    REALTIME = "realtime"
    """Each process follows its own monotonic clock; the plant integrates to the present."""
    LOCKSTEP = "lockstep"
    """The plant's simulated ticks drive every process; nothing sleeps."""


class Clock(Protocol):
    """Monotonic seconds since the clock's epoch, Unix wall time for stamps, and a wait."""

    def now_s(self) -> float:
        """Seconds since the epoch, in [s]."""
        ...

    def wall_s(self) -> float:
        """Unix wall time for the ``wall_s`` stamp of messages, in [s]."""
        ...

    def sleep_until(self, t_s: float) -> None:
        """Return once ``now_s() >= t_s`` (at once if already past)."""
        ...


class WallClock:
    """Monotonic seconds since construction (or since ``origin_monotonic_s``).

    Args:
        origin_monotonic_s: The ``time.monotonic()`` reading that is t = 0; default: now.
    """

    def __init__(self, origin_monotonic_s: float | None = None) -> None:
        self.origin = time.monotonic() if origin_monotonic_s is None else origin_monotonic_s

    def now_s(self) -> float:
        """Seconds since the origin, from ``time.monotonic``."""
        return time.monotonic() - self.origin

    def wall_s(self) -> float:
        """``time.time()``."""
        return time.time()

    def sleep_until(self, t_s: float) -> None:
        """Sleep until ``t_s``; the last 0.3 ms is spent yielding, for sub-ms accuracy."""
        while True:
            remaining = t_s - self.now_s()
            if remaining <= 0:
                return
            time.sleep(remaining - 3e-4 if remaining > 1e-3 else 0)


class SimClock:
    """Simulated time, set by whoever drives the run; ``wall_s`` is the same simulated time.

    Args:
        t0_s: The initial time, in [s].
    """

    def __init__(self, t0_s: float = 0.0) -> None:
        self.t_s = float(t0_s)

    def now_s(self) -> float:
        """The simulated time, in [s]."""
        return self.t_s

    def wall_s(self) -> float:
        """The simulated time again (messages stay deterministic), in [s]."""
        return max(self.t_s, 0.0)

    def sleep_until(self, t_s: float) -> None:
        """Jump to ``t_s`` if it lies ahead."""
        self.t_s = max(self.t_s, float(t_s))

    def advance_to(self, t_s: float) -> None:
        """Set the time (never backwards), in [s]."""
        self.sleep_until(t_s)
