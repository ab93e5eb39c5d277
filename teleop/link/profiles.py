"""Base delay profiles d(t): the delay [s] the link imposes on a message sent at time t [s].

Every profile is an immutable value that validates itself (finite parameters, times strictly
increasing, d(t) >= 0 wherever it can be evaluated) and has two methods: ``delay_at(t_s)``, and
``max_delay_s(start_s, end_s)``, the exact largest d(t) over a closed interval (each profile is
piecewise linear or a sinusoid, so its maximum is at an end or at a knot or crest inside). Jitter
is added on top of d(t) by :mod:`teleop.link.jitter`; the profile itself is deterministic.

Profiles:
    ConstantDelay   d(t) = delay_s.
    StepsDelay      piecewise constant: the delay of the last step whose time is <= t; before
                    the first step time, the first step's delay.
    RampDelay       from_s until start_s, linear to to_s at end_s, to_s afterwards.
    SinusoidDelay   mean_s + amplitude_s · sin(2π t / period_s + phase_rad), with
                    amplitude_s <= mean_s so that d(t) >= 0.
    TraceDelay      a recorded trace: linear interpolation between samples, held at the first
                    and last sample beyond the ends; ``start_s`` maps the trace's t = 0 to the
                    link's time axis. The process edge loads one from CSV
                    (:mod:`teleop.settings.trace_file`).

Each class's ``kind`` names it and ``KEY_PREFIX`` + a field name is that field's key in the
text form (``ramp_start_s``), which :mod:`teleop.settings.link` derives from them.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from teleop.errors import ConfigError
from teleop.link.validate import finite, nonnegative, positive


@dataclass(frozen=True)
class ConstantDelay:
    """d(t) = delay_s.

    Attributes:
        delay_s: The delay in [s], >= 0.
    """

    kind: ClassVar[str] = "constant"
    KEY_PREFIX: ClassVar[str] = ""
    delay_s: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "delay_s", nonnegative("delay_s", self.delay_s))

    def delay_at(self, t_s: float) -> float:
        """The base delay in [s] for a message sent at ``t_s`` [s]."""
        return self.delay_s

    def max_delay_s(self, start_s: float, end_s: float) -> float:
        """The largest d(t) in [s] for t in [start_s, end_s]."""
        return _largest(self, start_s, end_s, ())


@dataclass(frozen=True)
class StepsDelay:
    """Piecewise-constant delay.

    d(t) is the delay of the last step with ``t_k <= t``; before the first step time it is the
    first step's delay (held backwards, like a trace's first sample).

    Attributes:
        steps: ((t_s, delay_s), ...) with times in [s] strictly increasing and delays in [s] >= 0;
            at least one step.
    """

    kind: ClassVar[str] = "steps"
    KEY_PREFIX: ClassVar[str] = ""
    steps: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        try:
            pairs = [tuple(p) for p in self.steps]
        except TypeError:
            raise ConfigError("steps", self.steps, "must be a sequence of (t_s, delay_s)") from None
        if not pairs or any(len(p) != 2 for p in pairs):
            raise ConfigError("steps", self.steps, "must be a non-empty sequence of (t_s, delay_s)")
        clean = tuple((finite("steps", t), nonnegative("steps", d)) for t, d in pairs)
        for (t0, _), (t1, _) in zip(clean, clean[1:], strict=False):
            if not t1 > t0:
                raise ConfigError("steps", self.steps, "step times must be strictly increasing")
        object.__setattr__(self, "steps", clean)

    def delay_at(self, t_s: float) -> float:
        """The base delay in [s] for a message sent at ``t_s`` [s]."""
        k = bisect.bisect_right(self.steps, t_s, key=lambda step: step[0]) - 1
        return self.steps[max(k, 0)][1]

    def max_delay_s(self, start_s: float, end_s: float) -> float:
        """The largest d(t) in [s] for t in [start_s, end_s]."""
        return _largest(self, start_s, end_s, (t for t, _ in self.steps))


@dataclass(frozen=True)
class RampDelay:
    """Linear ramp of the delay between two instants, held before and after.

    Attributes:
        start_s: Time the ramp starts in [s].
        end_s: Time the ramp ends in [s], > start_s.
        from_s: Delay before and at start_s in [s], >= 0.
        to_s: Delay at and after end_s in [s], >= 0.
    """

    kind: ClassVar[str] = "ramp"
    KEY_PREFIX: ClassVar[str] = "ramp_"
    start_s: float
    end_s: float
    from_s: float
    to_s: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_s", finite("start_s", self.start_s))
        object.__setattr__(self, "end_s", finite("end_s", self.end_s))
        object.__setattr__(self, "from_s", nonnegative("from_s", self.from_s))
        object.__setattr__(self, "to_s", nonnegative("to_s", self.to_s))
        if not self.end_s > self.start_s:
            raise ConfigError("end_s", self.end_s, f"must be > start_s={self.start_s}")

    def delay_at(self, t_s: float) -> float:
        """The base delay in [s] for a message sent at ``t_s`` [s]."""
        if t_s <= self.start_s:
            return self.from_s
        if t_s >= self.end_s:
            return self.to_s
        frac = (t_s - self.start_s) / (self.end_s - self.start_s)
        # Convex combination: never leaves [min, max] of the endpoints, so never negative.
        return (1.0 - frac) * self.from_s + frac * self.to_s

    def max_delay_s(self, start_s: float, end_s: float) -> float:
        """The largest d(t) in [s] for t in [start_s, end_s]."""
        return _largest(self, start_s, end_s, (self.start_s, self.end_s))


@dataclass(frozen=True)
class SinusoidDelay:
    """d(t) = mean_s + amplitude_s · sin(2π t / period_s + phase_rad).

    Attributes:
        mean_s: Mean delay in [s], >= 0.
        amplitude_s: Amplitude in [s], in [0, mean_s] so d(t) >= 0 for every t.
        period_s: Period in [s], > 0.
        phase_rad: Phase at t = 0 in [rad].
    """

    kind: ClassVar[str] = "sinusoid"
    KEY_PREFIX: ClassVar[str] = "sin_"
    mean_s: float
    amplitude_s: float
    period_s: float
    phase_rad: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "mean_s", nonnegative("mean_s", self.mean_s))
        object.__setattr__(self, "amplitude_s", nonnegative("amplitude_s", self.amplitude_s))
        object.__setattr__(self, "period_s", positive("period_s", self.period_s))
        object.__setattr__(self, "phase_rad", finite("phase_rad", self.phase_rad))
        if not self.amplitude_s <= self.mean_s:
            raise ConfigError(
                "amplitude_s", self.amplitude_s, f"must be <= mean_s={self.mean_s} (d(t) >= 0)"
            )

    def delay_at(self, t_s: float) -> float:
        """The base delay in [s] for a message sent at ``t_s`` [s]."""
        d = self.mean_s + self.amplitude_s * math.sin(
            2.0 * math.pi * t_s / self.period_s + self.phase_rad
        )
        return max(0.0, d)  # rounding at amplitude_s == mean_s can give -1e-17

    def max_delay_s(self, start_s: float, end_s: float) -> float:
        """The largest d(t) in [s] for t in [start_s, end_s]."""
        # Crests at 2π t / period + phase = π/2 + 2πk; the first one at or after start_s:
        first = (0.25 - self.phase_rad / (2.0 * math.pi)) * self.period_s
        crest = first + math.ceil((start_s - first) / self.period_s) * self.period_s
        return _largest(self, start_s, end_s, (crest,))


@dataclass(frozen=True, eq=False)
class TraceDelay:
    """A recorded delay trace, replayed with linear interpolation.

    d(t) = interp(t − start_s; t_s, delay_s). Before the first sample the first delay is held,
    after the last sample the last delay is held (``numpy.interp`` semantics). A one-sample trace
    is a constant delay.

    Attributes:
        t_s: Sample times in [s] relative to the trace's own origin, shape (N,), N >= 1, strictly
            increasing.
        delay_s: Delay at each sample in [s], shape (N,), >= 0.
        start_s: Link time in [s] at which the trace's t = 0 plays.
    """

    kind: ClassVar[str] = "trace"
    KEY_PREFIX: ClassVar[str] = "trace_"
    t_s: np.ndarray
    delay_s: np.ndarray
    start_s: float = 0.0

    def __post_init__(self) -> None:
        t = _float_array("t_s", self.t_s)
        d = _float_array("delay_s", self.delay_s)
        if t.shape != d.shape:
            raise ConfigError("delay_s", d.shape, f"must have the shape of t_s {t.shape}")
        if t.size < 1:
            raise ConfigError("t_s", self.t_s, "must hold at least one sample")
        if not np.all(np.diff(t) > 0.0):
            k = int(np.argmin(np.diff(t) > 0.0)) + 1
            raise ConfigError("t_s", float(t[k]), f"sample {k}: times must be strictly increasing")
        if not np.all(d >= 0.0):
            k = int(np.argmin(d >= 0.0))
            raise ConfigError("delay_s", float(d[k]), f"sample {k}: must be >= 0")
        t.setflags(write=False)
        d.setflags(write=False)
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "delay_s", d)
        object.__setattr__(self, "start_s", finite("start_s", self.start_s))

    def delay_at(self, t_s: float) -> float:
        """The base delay in [s] for a message sent at ``t_s`` [s]."""
        return float(np.interp(t_s - self.start_s, self.t_s, self.delay_s))

    def max_delay_s(self, start_s: float, end_s: float) -> float:
        """The largest d(t) in [s] for t in [start_s, end_s]."""
        t = self.t_s + self.start_s
        inside = self.delay_s[(t >= start_s) & (t <= end_s)]
        ends = max(self.delay_at(start_s), self.delay_at(end_s))
        return max(ends, float(inside.max())) if inside.size else ends

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TraceDelay):
            return NotImplemented
        return (
            self.start_s == other.start_s
            and np.array_equal(self.t_s, other.t_s)
            and np.array_equal(self.delay_s, other.delay_s)
        )

    __hash__ = None  # type: ignore[assignment]


def _largest(profile, start_s: float, end_s: float, knots) -> float:
    """max d(t) over the interval's two ends and the given knots that fall inside it."""
    if not end_s >= start_s:
        raise ConfigError("end_s", end_s, f"must be >= start_s={start_s}")
    times = [start_s, end_s, *(t for t in knots if start_s <= t <= end_s)]
    return max(profile.delay_at(t) for t in times)


def _float_array(field: str, value: object) -> np.ndarray:
    try:
        a = np.array(value, dtype=float, copy=True)
    except (TypeError, ValueError):
        raise ConfigError(field, value, "must be a sequence of numbers") from None
    if a.ndim != 1:
        raise ConfigError(field, a.shape, "must be one-dimensional")
    if not np.all(np.isfinite(a)):
        k = int(np.argmin(np.isfinite(a)))
        raise ConfigError(field, float(a[k]), f"sample {k}: must be finite")
    return a


DelayProfile = ConstantDelay | StepsDelay | RampDelay | SinusoidDelay | TraceDelay
"""Any base delay profile."""
