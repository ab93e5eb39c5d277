"""Jitter distributions: the random part added to the base delay d(t).

The chosen delay of a message sent at t is ``max(0, d(t) + J)``. When a draw of J is more
negative than d(t) (possible for ``uniform`` and ``normal``, whose J is zero-mean), the delay is
clamped at 0: the message is released at its send time, never before. Clamping raises the mean
of the chosen delay above d(t) whenever jitter can exceed the mean; the ``lognormal`` and
``pareto`` jitters are non-negative and never clamp.

Each distribution maps one uniform variate u in [0, 1) to a draw by its inverse CDF, so a
message always consumes the same random numbers whatever the distribution (common random
numbers: changing the jitter of a seeded run leaves its loss and duplication pattern alone).

Distributions (``kind``: parameters):
    none:       J = 0.
    uniform:    J ~ U(−half_width_s, half_width_s).
    normal:     J ~ N(0, std_s²).
    lognormal:  J = median_s · exp(sigma · Z), Z ~ N(0, 1); J > 0, median median_s,
                mean median_s · exp(sigma² / 2).
    pareto:     Pareto type II (Lomax) with scale scale_s and shape α:
                P(J > x) = (1 + x / scale_s)^(−α) for x >= 0; J >= 0, heavy (power-law) tail,
                mean scale_s / (α − 1) for α > 1, infinite variance for α <= 2. It equals a
                classic Pareto (type I, minimum scale_s) shifted down by scale_s, so the added
                delay starts at 0.

Each class's ``kind`` names it and ``KEY_PREFIX`` + a field name is that field's key in the
text form (``jitter_std_s``), which :mod:`teleop.settings.link` derives from them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist
from typing import ClassVar

from teleop.link.validate import nonnegative, positive

_STD_NORMAL = NormalDist()
# rng.random() is in [0, 1); u = 0 would map to −inf under the normal inverse CDF.
_U_MIN = 2.0**-54


def _std_normal_quantile(u: float) -> float:
    return _STD_NORMAL.inv_cdf(max(u, _U_MIN))


@dataclass(frozen=True)
class NoJitter:
    """J = 0: the chosen delay is the base delay."""

    kind: ClassVar[str] = "none"
    KEY_PREFIX: ClassVar[str] = "jitter_"

    def sample(self, u: float) -> float:
        """The jitter in [s] for the uniform variate ``u`` in [0, 1)."""
        return 0.0


@dataclass(frozen=True)
class UniformJitter:
    """J ~ U(−half_width_s, half_width_s).

    Attributes:
        half_width_s: Half-width w in [s], >= 0.
    """

    kind: ClassVar[str] = "uniform"
    KEY_PREFIX: ClassVar[str] = "jitter_"
    half_width_s: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "half_width_s", nonnegative("half_width_s", self.half_width_s))

    def sample(self, u: float) -> float:
        """The jitter in [s] for the uniform variate ``u`` in [0, 1)."""
        return self.half_width_s * (2.0 * u - 1.0)


@dataclass(frozen=True)
class NormalJitter:
    """J ~ N(0, std_s²); the chosen delay is clamped at 0.

    Attributes:
        std_s: Standard deviation in [s], >= 0.
    """

    kind: ClassVar[str] = "normal"
    KEY_PREFIX: ClassVar[str] = "jitter_"
    std_s: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "std_s", nonnegative("std_s", self.std_s))

    def sample(self, u: float) -> float:
        """The jitter in [s] for the uniform variate ``u`` in [0, 1)."""
        return self.std_s * _std_normal_quantile(u)


@dataclass(frozen=True)
class LognormalJitter:
    """J = median_s · exp(sigma · Z), Z ~ N(0, 1): positive, right-skewed.

    Attributes:
        median_s: Median of J in [s], > 0.
        sigma: Standard deviation of ln J (dimensionless), >= 0.
    """

    kind: ClassVar[str] = "lognormal"
    KEY_PREFIX: ClassVar[str] = "jitter_"
    median_s: float
    sigma: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "median_s", positive("median_s", self.median_s))
        object.__setattr__(self, "sigma", nonnegative("sigma", self.sigma))

    def sample(self, u: float) -> float:
        """The jitter in [s] for the uniform variate ``u`` in [0, 1)."""
        return self.median_s * math.exp(self.sigma * _std_normal_quantile(u))


@dataclass(frozen=True)
class ParetoJitter:
    """Pareto type II (Lomax): P(J > x) = (1 + x / scale_s)^(−shape), x >= 0.

    Attributes:
        scale_s: Scale in [s], > 0.
        shape: Tail index α (dimensionless), > 0; smaller is heavier.
    """

    kind: ClassVar[str] = "pareto"
    KEY_PREFIX: ClassVar[str] = "jitter_"
    scale_s: float
    shape: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "scale_s", positive("scale_s", self.scale_s))
        object.__setattr__(self, "shape", positive("shape", self.shape))

    def sample(self, u: float) -> float:
        """The jitter in [s] for the uniform variate ``u`` in [0, 1)."""
        # Inverse of the survival function; 1 − u is in (0, 1], so the power is finite.
        return self.scale_s * ((1.0 - u) ** (-1.0 / self.shape) - 1.0)


Jitter = NoJitter | UniformJitter | NormalJitter | LognormalJitter | ParetoJitter
"""Any jitter distribution."""
