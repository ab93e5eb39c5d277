"""A derivative-free delay estimator to compare with the paper's gradient law (docs/controllers.md).

The paper's controller descends the gradient of J(D̂) = |X_P(1, t, D̂) − X(t)|² with the
sensitivity ∂X_P/∂D̂ (eqs. (26)-(34)). This one keeps its predictor (18) and its control law
κ (92) but finds D̂ by a *compass search* on the same replay error, with no sensitivity at all:
each tick it replays the last β seconds under three candidate delays, D̂ − Δ, D̂ and D̂ + Δ,
moves D̂ to the best of them, and doubles the step Δ after a move, halves it otherwise. The
question it answers: what does the gradient buy, for what compute?

Run it like the built-in controllers::

    teleop experiment paper-under --controller docs/examples/compass_search.py:CompassSearch

Its parameters are class attributes; a subclass is a variant
(``class Coarse(CompassSearch): max_step_s = 0.32``, then ``--controller ...:Coarse``).
"""

from __future__ import annotations

from bisect import bisect_left

import numpy as np

from teleop.control.controller import ControllerConfig
from teleop.control.estimator import replay
from teleop.control.feedback_linearization import kappa
from teleop.control.history import HeldInputHistory
from teleop.control.interface import ControlOutput
from teleop.control.predictor import predict
from teleop.robot.arm import ArmModel
from teleop.trajectory import JointTrajectory


class CompassSearch:
    """The paper's predictor and κ; D̂ by a compass search on the replay error.

    The replay length β, the bounds [D_min, D_max] and D̂0 are the config's (``--beta``,
    ``--d-min``, ``--d-max``, ``--initial-estimate``); γ and ``--gradient`` are not used.
    """

    adapts = True  # metrics.json: "adaptive": true
    predicts = True  # metrics.json: "predictor": true

    initial_step_s = 0.02
    """Δ at the start, in [s]."""
    min_step_s = 0.0025
    """Smallest Δ (the resolution of D̂), in [s]."""
    max_step_s = 0.16
    """Largest Δ, in [s]."""

    def __init__(
        self,
        arm: ArmModel,
        trajectory: JointTrajectory,
        config: ControllerConfig,
        initial_u: np.ndarray,
    ) -> None:
        self.arm = arm
        self.trajectory = trajectory
        self.config = config
        est = config.estimator
        # The replay reaches back β + D̂ + Δ from t; keep a little more.
        keep = est.d_max_s + est.beta_s + self.max_step_s + 2 * config.period_s
        self.history = HeldInputHistory(initial_u, keep_s=keep)
        self.delay_estimate_s = float(config.initial_estimate_s)
        self.step_s = float(self.initial_step_s)
        self._keep_s = keep
        self._times: list[float] = []
        self._states: list[np.ndarray] = []

    def _cost(self, x0: np.ndarray, t0: float, t: float, d: float, x: np.ndarray) -> float:
        """J(d) = |X_P(1, t, d) − X(t)|², the replay from X(t0) under U(s − d)."""
        e = replay(self.arm, x0, t0, t, d, self.history, self.config.estimator.max_step_s) - x
        return float(e @ e)

    def _search(self, t: float, x: np.ndarray) -> float:
        """One compass step on D̂; returns the replay error |X_P − X(t)| at the old D̂."""
        est = self.config.estimator
        i = bisect_left(self._times, t - est.beta_s - 1e-9)  # X(t − β), or the oldest after it
        if i >= len(self._times) - 1:
            return 0.0
        t0, x0 = self._times[i], self._states[i]
        d = self.delay_estimate_s
        # A delay longer than the run so far is not observable (every candidate replays the
        # initial input alike): the search does not climb past the elapsed time.
        hi = max(d, min(est.d_max_s, t - self._times[0]))
        here = best = self._cost(x0, t0, t, d, x)
        best_d = d
        for cand in (d - self.step_s, d + self.step_s):
            c = min(hi, max(est.d_min_s, cand))
            if c != d and (j := self._cost(x0, t0, t, c, x)) < best:
                best, best_d = j, c
        if best_d != d:
            self.step_s = min(2 * self.step_s, self.max_step_s)
        else:
            self.step_s = max(self.step_s / 2, self.min_step_s)
        self.delay_estimate_s = best_d
        return float(np.sqrt(here))

    def compute(self, t_s: float, x: np.ndarray) -> ControlOutput:
        """Search D̂, predict X(t + D̂) by (18), apply κ (92), saturate as the actuator does."""
        cfg = self.config
        x = np.array(x, dtype=float)
        self._times.append(t_s)
        self._states.append(x)
        if len(self._times) > 256 and t_s - self._times[128] > self._keep_s:
            del self._times[1:129]  # keep the first: the run's start time
            del self._states[1:129]
        err = self._search(t_s, x)
        horizon = self.delay_estimate_s
        x_pred = predict(self.arm, x, t_s, horizon, self.history, cfg.predictor_max_step_s)
        q_r, qd_r, qdd_r = self.trajectory.sample(t_s + horizon)
        tau = kappa(self.arm, x_pred, q_r, qd_r, qdd_r, cfg.k1, cfg.k2)
        lim = self.arm.effort_limit_Nm
        sent = np.clip(tau, -lim, lim) if np.all(np.isfinite(tau)) else self.history.value(t_s)
        return ControlOutput(tau, sent, horizon, err, x_pred)

    def commit(self, sent_at_s: float, tau_sent: np.ndarray) -> None:
        """The command left at ``sent_at_s``: it enters the held-input history."""
        self.history.append(sent_at_s, tau_sent)
