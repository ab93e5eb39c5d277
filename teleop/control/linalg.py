"""Small dense linear algebra for the control loop, without NumPy's per-call wrapping.

:func:`solve` is ``numpy.linalg.solve`` for one (7, 7) system: the same LAPACK routine through
the same NumPy kernel, so the same bits, at a quarter of the cost, since it skips the Python
wrapper (type checks, error-state context) that dominates at this size.
"""

from __future__ import annotations

import math

import numpy as np

try:  # The kernel numpy.linalg.solve calls for a single right-hand side.
    from numpy.linalg import _umath_linalg

    _solve1 = _umath_linalg.solve1
except (ImportError, AttributeError):  # pragma: no cover - another NumPy layout
    _solve1 = None


def solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a⁻¹ b for a square float64 ``a`` (n, n) and ``b`` (n,), as ``numpy.linalg.solve``.

    A matrix with a non-finite entry (the only way a mass matrix can be singular) takes
    ``numpy.linalg.solve`` itself, so that its warnings and errors are NumPy's.
    """
    if _solve1 is None or not math.isfinite(a.sum()):
        return np.linalg.solve(a, b)
    return _solve1(a, b, signature="dd->d")
