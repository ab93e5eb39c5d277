"""The one summary of a sample of times that every report uses: count, median, p99, max; and
how many samples a process keeps for it."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

MAX_SAMPLES = 1 << 20
"""Per-message samples a process keeps for its report (each list of them): ~3 h at 100 Hz."""


def summary(values: Iterable[float], scale: float = 1.0) -> dict[str, float | int | None]:
    """``n``, ``median``, ``p99`` and ``max`` of ``values`` times ``scale``.

    Percentiles are numpy's (linear interpolation); an empty sample gives None for each.

    Args:
        values: The sample (any iterable of numbers).
        scale: Multiplies every figure (1e3 turns seconds into milliseconds).
    """
    a = np.fromiter(values, dtype=float)
    if a.size == 0:
        return {"n": 0, "median": None, "p99": None, "max": None}
    p50, p99 = np.percentile(a, [50.0, 99.0])
    return {
        "n": int(a.size),
        "median": float(p50 * scale),
        "p99": float(p99 * scale),
        "max": float(a.max() * scale),
    }
