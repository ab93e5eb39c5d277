"""NaN-safe validators of the link's scalar parameters; each raises ``ConfigError``.

Every check tests finiteness before comparing, so a NaN can never pass a range test.
"""

from __future__ import annotations

import math
from numbers import Real

from teleop.errors import ConfigError


def finite(field: str, value: object) -> float:
    """``value`` as a finite float.

    Raises:
        ConfigError: ``value`` is not a real number (bools excluded) or is NaN/inf.
    """
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ConfigError(field, value, "must be a real number")
    x = float(value)
    if not math.isfinite(x):
        raise ConfigError(field, value, "must be finite")
    return x


def nonnegative(field: str, value: object) -> float:
    """``value`` as a finite float >= 0.

    Raises:
        ConfigError: ``value`` is not finite or is negative.
    """
    x = finite(field, value)
    if not x >= 0.0:
        raise ConfigError(field, value, "must be >= 0")
    return x


def positive(field: str, value: object) -> float:
    """``value`` as a finite float > 0.

    Raises:
        ConfigError: ``value`` is not finite or is <= 0.
    """
    x = finite(field, value)
    if not x > 0.0:
        raise ConfigError(field, value, "must be > 0")
    return x


def probability(field: str, value: object) -> float:
    """``value`` as a float in [0, 1].

    Raises:
        ConfigError: ``value`` is not finite or lies outside [0, 1].
    """
    x = finite(field, value)
    if not 0.0 <= x <= 1.0:
        raise ConfigError(field, value, "must be a probability in [0, 1]")
    return x
