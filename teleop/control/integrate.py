"""RK4 integration of the arm's state-space model f0, eq. (3), under a held input."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from math import ceil

import numpy as np

from teleop.control.history import Segment
from teleop.robot.arm import ArmModel

Dynamics = Callable[[np.ndarray, np.ndarray], np.ndarray]


def rk4_step(f: Dynamics, x: np.ndarray, u: np.ndarray, h: float) -> np.ndarray:
    """One classical Runge-Kutta step of ẋ = f(x, u) with u held over the step.

    Args:
        f: The vector field f(x, u).
        x: State at the start of the step.
        u: Input held over the step.
        h: Step length, in [s].

    Returns:
        The state after ``h``.
    """
    k1 = f(x, u)
    k2 = f(x + 0.5 * h * k1, u)
    k3 = f(x + 0.5 * h * k2, u)
    k4 = f(x + h * k3, u)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def substeps(length_s: float, max_step_s: float) -> int:
    """How many equal RK4 steps cover ``length_s`` with none longer than ``max_step_s``."""
    return max(1, ceil(length_s / max_step_s - 1e-9))


def integrate_held(
    arm: ArmModel, x: np.ndarray, segments: Sequence[Segment], max_step_s: float
) -> np.ndarray:
    """Integrate f0 from ``x`` across consecutive held-input segments.

    Each segment is integrated with its own held input, in equal RK4 steps of at most
    ``max_step_s``; a segment is never straddled by a step, so the zero-order hold is exact.

    Returns:
        The state at the end of the last segment, (14,).
    """
    f = arm.f0
    for seg in segments:
        length = seg.end_s - seg.start_s
        n = substeps(length, max_step_s)
        h = length / n
        for _ in range(n):
            x = rk4_step(f, x, seg.u, h)
    return x
