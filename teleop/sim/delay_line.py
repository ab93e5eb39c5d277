"""An exact constant transport delay on the command path, in simulated time."""

from __future__ import annotations

from collections import deque

import numpy as np

from teleop.errors import ConfigError


class TransportDelay:
    """Delivers every command exactly ``delay_s`` after it was sent, in order.

    Args:
        delay_s: The delay D ≥ 0, in [s].
    """

    def __init__(self, delay_s: float) -> None:
        if not (np.isfinite(delay_s) and delay_s >= 0):
            raise ConfigError("delay_s", delay_s, "must be finite and >= 0")
        self.delay_s = float(delay_s)
        self._queue: deque[tuple[float, np.ndarray]] = deque()

    def send(self, t_s: float, tau: np.ndarray) -> None:
        """Enqueue a command sent at ``t_s``."""
        self._queue.append((t_s + self.delay_s, np.array(tau, dtype=float)))

    def delay_at(self, t_s: float) -> float:
        """The delay a command sent at ``t_s`` experiences, in [s]."""
        return self.delay_s

    def arrivals_before(self, t_s: float) -> list[tuple[float, np.ndarray]]:
        """Pop the (arrival time, command) pairs arriving before ``t_s``, in order."""
        out = []
        while self._queue and self._queue[0][0] < t_s - 1e-12:
            out.append(self._queue.popleft())
        return out
