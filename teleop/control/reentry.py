"""The reference after a re-arm: a fresh lead-in from the held pose back onto the reference.

When the plant leaves HOLD, the operator restarts its controller from the arm's current state
the way a run starts (:class:`teleop.loop.operator.OperatorNode`). The reference it tracks is

    r(t) = q_h                               for t < t_b,
    r(t) = q_h + S(τ) (q_R(t) − q_h)         for t_b ≤ t < t_b + T,  τ = (t − t_b) / T,
    r(t) = q_R(t)                            after,

with q_h the held pose, q_R the run's reference, t_b = t_r + L the end of the lead-in (t_r the
re-arm as the operator saw it, L the frozen delay estimate: the paper's lead-in equals the
estimate, so that the first commands, which reach the arm L later, find it where the prediction
says) and S the order-5 smoothstep of :mod:`teleop.trajectory`. Derivatives follow the Leibniz
rule, r⁽ⁿ⁾ = Σₖ C(n, k) S⁽ᵏ⁾(τ) T⁻ᵏ (q_R − q_h)⁽ⁿ⁻ᵏ⁾; since S⁽ᵏ⁾ vanishes at both ends for
k = 1..5 (and S(0) = 0, S(1) = 1), r is C5 at both joins, as q_R is.

The blend's length T (:func:`blend_duration_s`) keeps its own speed term, S'(τ) (q_R − q_h) / T,
under a share of each joint's URDF velocity limit: over the blend, |q_R,i(t) − q_h,i| never
exceeds the largest distance from q_h,i to a waypoint of the segments the blend overlaps (each
segment of q_R stays between its two waypoints), so T ≥ max|S'| · that span / (share · v_i) on
every joint gives |ṙ_i| ≤ share · v_i + max |q̇_R,i|.

Pure: no I/O, no clock.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb

import numpy as np

from teleop.errors import ConfigError
from teleop.robot.arm import NQ
from teleop.trajectory import SMOOTHNESS, JointTrajectory

#: The share of a joint's velocity limit the blend's own speed term may take.
SPEED_SHARE = 0.25

#: The unit rest-to-rest segment: its k-th derivative at τ is S⁽ᵏ⁾(τ) (the same polynomial as
#: every segment of a :class:`JointTrajectory`).
_UNIT = JointTrajectory(np.vstack((np.zeros(NQ), np.ones(NQ))), np.ones(1))


def smoothstep(tau: float, order: int) -> float:
    """S⁽ᵒʳᵈᵉʳ⁾(τ) of the order-5 smoothstep, τ in [0, 1] (S = 0 before, 1 after)."""
    return float(_UNIT.derivative(tau, order)[0])


#: max |S'| on [0, 1], at τ = 1/2 (S' = 2772 τ⁵ (1 − τ)⁵).
SMOOTHSTEP_MAX_SLOPE = smoothstep(0.5, 1)


def waypoint_span_rad(
    reference: JointTrajectory, q_hold_rad: np.ndarray, t0_s: float, t1_s: float
) -> np.ndarray:
    """A bound on max |q_R,i(t) − q_h,i| over t in [t0, t1], per joint: the farthest waypoint of
    the segments (or the rest before and after them) the interval overlaps, (7,), in [rad]."""
    starts, w = reference.segment_starts_s, reference.waypoints_rad
    last = len(w) - 1
    first = max(int(np.searchsorted(starts, t0_s, side="right")) - 1, 0)
    end = min(int(np.searchsorted(starts, t1_s, side="right")), last)
    return np.max(np.abs(w[first : end + 1] - np.asarray(q_hold_rad, dtype=float)), axis=0)


def blend_duration_s(
    reference: JointTrajectory,
    q_hold_rad: np.ndarray,
    start_s: float,
    velocity_limit_rad_s: np.ndarray,
    floor_s: float,
    share: float = SPEED_SHARE,
) -> float:
    """The blend's length T: the shortest T ≥ floor with T ≥ maxᵢ max|S'| · spanᵢ / (share · vᵢ),
    span over [start, start + T] (:func:`waypoint_span_rad`), in [s].

    The span grows with T through finitely many values, so the fixed point
    T ← max(floor, maxᵢ max|S'| · spanᵢ(T) / (share · vᵢ)), from the floor, ends within as many
    steps as the reference has segments (plus one).

    Args:
        reference: The run's reference q_R.
        q_hold_rad: The held pose q_h, (7,), in [rad].
        start_s: When the blend begins, in [s].
        velocity_limit_rad_s: The joints' speed limits v, (7,), > 0, in [rad/s].
        floor_s: The shortest blend, > 0, in [s].
        share: The share of v the blend's own speed term may take, in (0, 1].
    """
    v = np.asarray(velocity_limit_rad_s, dtype=float)
    if v.shape != (NQ,) or not np.all(v > 0):
        raise ConfigError("velocity_limit_rad_s", v, "must be 7 values > 0")
    if not (np.isfinite(floor_s) and floor_s > 0):
        raise ConfigError("floor_s", floor_s, "must be finite and > 0")
    if not 0 < share <= 1:
        raise ConfigError("share", share, "must lie in (0, 1]")
    if not np.isfinite(start_s):
        raise ConfigError("start_s", start_s, "must be finite")
    T = float(floor_s)
    while True:
        span = waypoint_span_rad(reference, q_hold_rad, start_s, start_s + T)
        need = max(float(floor_s), float(np.max(SMOOTHSTEP_MAX_SLOPE * span / (share * v))))
        if need <= T:
            return T
        T = need


@dataclass(frozen=True, eq=False)
class ReentryReference:
    """r(t): stationary at the held pose until ``blend_start_s``, a C5 blend onto the reference
    over ``blend_s``, then the reference itself (see the module's text). Read like a
    :class:`JointTrajectory`: :meth:`derivative`, :meth:`sample`, :attr:`duration_s`.

    Attributes:
        reference: The run's reference q_R.
        q_hold_rad: The held pose q_h, (7,), in [rad].
        blend_start_s: t_b, when the blend begins (the re-arm plus the lead-in), in [s].
        blend_s: T, the blend's length, > 0, in [s].
    """

    reference: JointTrajectory
    q_hold_rad: np.ndarray
    blend_start_s: float
    blend_s: float

    def __post_init__(self) -> None:
        q = np.array(self.q_hold_rad, dtype=float)
        if q.shape != (NQ,) or not np.all(np.isfinite(q)):
            raise ConfigError("q_hold_rad", self.q_hold_rad, f"must be {NQ} finite values")
        if not np.isfinite(self.blend_start_s):
            raise ConfigError("blend_start_s", self.blend_start_s, "must be finite")
        if not (np.isfinite(self.blend_s) and self.blend_s > 0):
            raise ConfigError("blend_s", self.blend_s, "must be finite and > 0")
        q.setflags(write=False)
        object.__setattr__(self, "q_hold_rad", q)

    @property
    def blend_end_s(self) -> float:
        """When r becomes q_R, in [s]."""
        return self.blend_start_s + self.blend_s

    @property
    def duration_s(self) -> float:
        """From then on r is at rest (as :attr:`JointTrajectory.duration_s`), in [s]."""
        return max(self.blend_end_s, self.reference.duration_s)

    def derivative(self, t_s: float, order: int) -> np.ndarray:
        """The ``order``-th time derivative of r at ``t_s``, (7,), in [rad/sᵒʳᵈᵉʳ].

        Closed on the left, as :meth:`JointTrajectory.derivative`: at t_b the blend is
        evaluated, at t_b + T the reference (both sides agree up to order 5).
        """
        if not 0 <= order <= SMOOTHNESS + 2:
            raise ValueError(f"order must be in 0..{SMOOTHNESS + 2}, got {order}")
        if t_s < self.blend_start_s:
            return self.q_hold_rad.copy() if order == 0 else np.zeros(NQ)
        ref = self.reference
        if t_s >= self.blend_end_s:
            return ref.derivative(t_s, order)
        T = self.blend_s
        tau = (t_s - self.blend_start_s) / T
        out = self.q_hold_rad.copy() if order == 0 else np.zeros(NQ)
        for k in range(order + 1):
            m = order - k  # the order of (q_R − q_h) in this term
            e = ref.derivative(t_s, 0) - self.q_hold_rad if m == 0 else ref.derivative(t_s, m)
            out += comb(order, k) * smoothstep(tau, k) / T**k * e
        return out

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(r, ṙ, r̈) at ``t_s``, each (7,), in [rad], [rad/s], [rad/s²]."""
        return self.derivative(t_s, 0), self.derivative(t_s, 1), self.derivative(t_s, 2)


def reentry_reference(
    reference: JointTrajectory,
    q_hold_rad: np.ndarray,
    rearm_s: float,
    lead_in_s: float,
    velocity_limit_rad_s: np.ndarray,
    floor_s: float,
    share: float = SPEED_SHARE,
) -> ReentryReference:
    """The re-entry from ``q_hold_rad`` at ``rearm_s``: a lead-in of ``lead_in_s`` (the frozen
    D̂), then a blend of :func:`blend_duration_s` onto ``reference``."""
    if not (np.isfinite(lead_in_s) and lead_in_s >= 0):
        raise ConfigError("lead_in_s", lead_in_s, "must be finite and >= 0")
    start = rearm_s + lead_in_s
    blend = blend_duration_s(reference, q_hold_rad, start, velocity_limit_rad_s, floor_s, share)
    return ReentryReference(reference, q_hold_rad, start, blend)


__all__ = [
    "SMOOTHSTEP_MAX_SLOPE",
    "SPEED_SHARE",
    "ReentryReference",
    "blend_duration_s",
    "reentry_reference",
    "smoothstep",
    "waypoint_span_rad",
]
