"""The state predictor p̂(1, t) = X(t + D̂), eq. (18), under the held input history."""

from __future__ import annotations

import numpy as np

from teleop.control.history import HeldInputHistory
from teleop.control.integrate import integrate_window
from teleop.robot.arm import ArmModel


def predict(
    arm: ArmModel,
    x: np.ndarray,
    t_s: float,
    horizon_s: float,
    history: HeldInputHistory,
    max_step_s: float,
    shift_s: float | None = None,
) -> np.ndarray:
    """Predict the state ``horizon_s`` ahead, eq. (18).

    Under the estimate D̂ = ``horizon_s`` the inputs that reach the arm during [t, t + D̂] are the
    commands sent during [t − D̂, t), i.e. the held signal s ↦ U(s − D̂). Each held interval is
    integrated with its own input; a D̂ that is not a multiple of the command period gives a
    partial first interval (docs/numerics.md). Integrating X rather than Z is equivalent, since
    Z(t + D̂) = X(t + D̂) − X_R(t + D̂) and X_R is known in advance (Assumption 4).

    Args:
        arm: The arm model.
        x: Measured state X(t) = [q, q̇], (14,).
        t_s: Current time t, in [s].
        horizon_s: The prediction horizon D̂ ≥ 0, in [s].
        history: Commands sent before t.
        max_step_s: Longest RK4 step, in [s].
        shift_s: The delay of the inputs, U(s − ``shift_s``); None: ``horizon_s``. Less than
            the horizon for a state measured before the tick: from its measurement at t to
            the tick's t + D̂ (horizon D̂ + its lag) under U(s − D̂)
            (:mod:`teleop.control.controller`).

    Returns:
        X(t + ``horizon_s``), (14,); ``x`` itself when the horizon is 0.
    """
    shift = horizon_s if shift_s is None else shift_s
    return integrate_window(arm, x, history, t_s, t_s + horizon_s, shift, max_step_s)
