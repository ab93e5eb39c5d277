"""C5 joint-space reference trajectories (Assumption 1): rest-to-rest segments between waypoints.

Each segment blends two waypoints with the order-5 smoothstep S(τ), the degree-11 polynomial with
S(0) = 0, S(1) = 1 and S⁽ᵏ⁾(0) = S⁽ᵏ⁾(1) = 0 for k = 1..5. Every derivative up to the fifth is
therefore zero at each waypoint, so q_R is C5 across segment joins (and C5 into the stationary
lead-in and the final hold). The reference is stationary at the first waypoint for ``lead_in_s``
seconds (the paper's protocol, §VII: as long as the initial delay estimate) and stays at the last
waypoint after the end.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb

import numpy as np
from numpy.polynomial import polynomial as npoly

from teleop.errors import TrajectoryError
from teleop.robot.arm import NQ

SMOOTHNESS = 5  # derivatives 1..5 vanish at the ends of every segment


def _smoothstep_coefficients(n: int) -> np.ndarray:
    """Power-basis coefficients (lowest first) of the order-n smoothstep, degree 2n + 1."""
    c = np.zeros(2 * n + 2)
    for k in range(n + 1):
        c[n + 1 + k] = comb(n + k, k) * comb(2 * n + 1, n - k) * (-1) ** k
    return c


_S = [_smoothstep_coefficients(SMOOTHNESS)]
for _ in range(SMOOTHNESS + 2):
    _S.append(npoly.polyder(_S[-1]))


@dataclass(frozen=True, eq=False)
class JointTrajectory:
    """A piecewise C5 rest-to-rest joint trajectory.

    Attributes:
        waypoints_rad: Joint positions at the segment ends, shape (K + 1, 7), in [rad].
        durations_s: Duration of each of the K segments, shape (K,), in [s].
        lead_in_s: Stationary time at the first waypoint before the first segment, in [s].
    """

    waypoints_rad: np.ndarray
    durations_s: np.ndarray
    lead_in_s: float = 0.0

    def __post_init__(self) -> None:
        w = np.asarray(self.waypoints_rad, dtype=float)
        d = np.asarray(self.durations_s, dtype=float).reshape(-1)
        if w.ndim != 2 or w.shape[1] != NQ:
            raise TrajectoryError(
                f"waypoints must have {NQ} joint values each, got shape {np.shape(w)}"
            )
        if w.shape[0] < 2:
            raise TrajectoryError("a trajectory needs at least two waypoints")
        if not np.all(np.isfinite(w)):
            raise TrajectoryError("waypoints must be finite")
        if d.shape != (w.shape[0] - 1,):
            raise TrajectoryError(
                f"{w.shape[0]} waypoints need {w.shape[0] - 1} segment durations, got {d.size}"
            )
        if not np.all(np.isfinite(d) & (d > 0)):
            raise TrajectoryError(f"segment durations must be finite and > 0, got {d.tolist()}")
        if not (np.isfinite(self.lead_in_s) and self.lead_in_s >= 0):
            raise TrajectoryError(f"lead_in_s={self.lead_in_s!r} must be finite and >= 0")
        w.setflags(write=False)
        d.setflags(write=False)
        object.__setattr__(self, "waypoints_rad", w)
        object.__setattr__(self, "durations_s", d)
        object.__setattr__(self, "_starts", self.lead_in_s + np.concatenate(([0.0], np.cumsum(d))))

    @property
    def duration_s(self) -> float:
        """Lead-in plus all segments, in [s]."""
        return float(self._starts[-1])

    @property
    def segment_starts_s(self) -> np.ndarray:
        """Start time of each segment and the end time, shape (K + 1,), in [s]."""
        return self._starts.copy()

    def with_lead_in(self, lead_in_s: float) -> JointTrajectory:
        """The same motion preceded by a different stationary lead-in."""
        return JointTrajectory(self.waypoints_rad, self.durations_s, lead_in_s)

    def derivative(self, t_s: float, order: int) -> np.ndarray:
        """The ``order``-th time derivative of q_R at ``t_s``, shape (7,), in [rad/sᵒʳᵈᵉʳ].

        Segments are closed on the left: at a join the next segment is evaluated (both sides agree
        up to order 5 by construction).
        """
        if not 0 <= order <= SMOOTHNESS + 2:
            raise ValueError(f"order must be in 0..{SMOOTHNESS + 2}, got {order}")
        starts = self._starts
        w = self.waypoints_rad
        if t_s < starts[0]:
            return w[0].copy() if order == 0 else np.zeros(NQ)
        if t_s >= starts[-1]:
            return w[-1].copy() if order == 0 else np.zeros(NQ)
        j = int(np.searchsorted(starts, t_s, side="right")) - 1
        T = self.durations_s[j]
        tau = (t_s - starts[j]) / T
        s = npoly.polyval(tau, _S[order]) / T**order
        delta = w[j + 1] - w[j]
        return (w[j] if order == 0 else 0.0) + delta * s

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """X_R(t) = (q_R, q̇_R, q̈_R) at ``t_s``, each (7,), in [rad], [rad/s], [rad/s²]."""
        return self.derivative(t_s, 0), self.derivative(t_s, 1), self.derivative(t_s, 2)


def pick_and_place(lead_in_s: float = 0.0) -> JointTrajectory:
    """The default 6-s pick-and-place: home, pre-grasp, grasp, transfer, place, home.

    Poses keep the shoulder pitch moderate and the elbow bent (forearm down), so the
    feedforward torque stays well under the effort limits (docs/numerics.md); see
    ``tests/test_trajectory.py`` for the measured peaks.
    """
    # Columns: s0, s1, e0, e1, w0, w1, w2 [rad]. The forearm roll w0 and the wrist roll w2 stay
    # put: their inertias (≈ 0.04-0.06 kg·m²) are so small that the half-period lag of a 100-Hz
    # held command on the coupling torques alone costs them ≈ 10 mrad of tracking error.
    home = [0.00, 0.35, 0.00, 1.20, 0.00, 0.40, 0.00]
    pre_grasp = [-0.45, 0.50, 0.20, 1.40, 0.00, 0.30, 0.00]
    grasp = [-0.50, 0.65, 0.25, 1.35, 0.00, 0.45, 0.00]
    transfer = [-0.05, 0.40, -0.10, 1.10, 0.00, 0.55, 0.00]
    place = [0.40, 0.55, -0.25, 1.30, 0.00, 0.45, 0.00]
    waypoints = np.array([home, pre_grasp, grasp, transfer, place, home])
    return JointTrajectory(waypoints, np.full(5, 1.2), lead_in_s)
