"""How the viewer maps message stamps to the recording's timelines.

Every row is logged on two timelines (:mod:`teleop.recording.paths`):

* ``wall``: the sender's Unix time, ``msg.wall_s``, in both modes.
* ``sim_time``:
  - **lockstep**: ``msg.t_s``, the plant's simulated time, which every process stamps;
  - **realtime**: each process stamps ``t_s`` with its own monotonic clock, so ``t_s`` values of
    different senders do not compare. The viewer puts everything on the operator's scenario
    clock instead: ``sim_time = msg.wall_s - offset`` with ``offset = wall_s - t_s`` of the first
    ControllerTelemetry received. Before that one arrives, ``offset`` is the viewer's start
    (Unix time), so early states show as seconds since the viewer started.
"""

from __future__ import annotations

import math

from teleop.errors import ConfigError
from teleop.messages import ControllerTelemetry, Message
from teleop_viewer.config import CLOCKS


class TimeMapper:
    """Maps a message to its ``(sim_time, wall)`` stamps [s].

    Attributes:
        clock: ``"realtime"`` or ``"lockstep"``.
        offset_s: Realtime only: Unix time of the operator's t = 0 [s]; the viewer's start until
            the first ControllerTelemetry.
        synced: Whether ``offset_s`` comes from a ControllerTelemetry.
        latest_sim_s: Largest ``sim_time`` mapped so far [s] (stamps the viewer's own counters
            in lockstep).
    """

    def __init__(self, clock: str, start_wall_s: float) -> None:
        """Set up the mapping.

        Args:
            clock: ``"realtime"`` or ``"lockstep"``.
            start_wall_s: The viewer's start, Unix [s].

        Raises:
            ConfigError: if ``clock`` is unknown or ``start_wall_s`` is not finite.
        """
        if clock not in CLOCKS:
            raise ConfigError("clock", clock, f"must be one of {', '.join(CLOCKS)}")
        if not math.isfinite(start_wall_s):
            raise ConfigError("start_wall_s", start_wall_s, "must be finite Unix time [s]")
        self.clock = clock
        self.offset_s = float(start_wall_s)
        self.synced = False
        self.latest_sim_s = 0.0

    def stamp(self, msg: Message) -> tuple[float, float]:
        """The ``(sim_time, wall)`` of ``msg`` in [s]; learns the realtime offset from it.

        Args:
            msg: A decoded message (its ``t_s`` and ``wall_s`` are finite and >= 0).

        Returns:
            ``(sim_s, wall_s)``.
        """
        if self.clock == "lockstep":
            sim_s = msg.t_s
        else:
            if not self.synced and isinstance(msg, ControllerTelemetry):
                self.offset_s = msg.wall_s - msg.t_s
                self.synced = True
            sim_s = msg.wall_s - self.offset_s
        if sim_s > self.latest_sim_s:
            self.latest_sim_s = sim_s
        return sim_s, msg.wall_s

    def now(self, wall_now_s: float) -> tuple[float, float]:
        """Stamps for the viewer's own records at Unix time ``wall_now_s``.

        Lockstep has no clock but the plant's, so the latest simulated time seen is used.
        """
        if self.clock == "lockstep":
            return self.latest_sim_s, wall_now_s
        return wall_now_s - self.offset_s, wall_now_s


class FrameGate:
    """Decimates a stream to ``rate_hz``: the first sample at or after each period boundary.

    Same rule as :func:`teleop.recording.streams.decimate` (a grid from the first sample), applied
    one sample at a time. A jump back in time (the realtime offset being learned, a restarted
    plant) restarts the grid.
    """

    def __init__(self, rate_hz: float) -> None:
        """Args:
            rate_hz: Output rate in [Hz], positive and finite.

        Raises:
            ConfigError: if ``rate_hz`` is not positive and finite.
        """
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ConfigError("arm_rate_hz", rate_hz, "must be a positive rate in [Hz]")
        self.period_s = 1.0 / rate_hz
        self._origin_s: float | None = None
        self._next_s = 0.0
        self._last_s = -math.inf

    def due(self, t_s: float) -> bool:
        """Whether the sample at ``t_s`` [s] is to be kept."""
        if self._origin_s is None or t_s < self._last_s - self.period_s:
            self._origin_s, self._next_s = t_s, t_s
        self._last_s = t_s
        if t_s < self._next_s - 1e-12:
            return False
        k = math.floor((t_s - self._origin_s) / self.period_s + 1e-9) + 1
        self._next_s = self._origin_s + k * self.period_s
        return True
