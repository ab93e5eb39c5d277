"""The delay-free tracking law κ, eq. (92): feedback linearization with gains k1, k2."""

from __future__ import annotations

import numpy as np

from teleop.robot.arm import NQ, ArmModel


def kappa(
    arm: ArmModel,
    x: np.ndarray,
    q_ref: np.ndarray,
    qd_ref: np.ndarray,
    qdd_ref: np.ndarray,
    k1: float,
    k2: float,
) -> np.ndarray:
    """κ(Z, X_R) = M(q) [q̈_R − k1 k2 z − (k1 + k2) ż] + N(q, q̇), eq. (92).

    With z = q − q_R and q = z + q_R (so M(z + q_R) = M(q)), the closed loop without delay is
    z̈ + (k1 + k2) ż + k1 k2 z = 0: poles at −k1 and −k2.

    Args:
        arm: The arm model (N includes the joint damping).
        x: The (predicted) state [q, q̇], (14,), in [rad], [rad/s].
        q_ref: q_R at the same instant, (7,), in [rad].
        qd_ref: q̇_R, (7,), in [rad/s].
        qdd_ref: q̈_R, (7,), in [rad/s²].
        k1: First gain, in [1/s].
        k2: Second gain, in [1/s].

    Returns:
        The torque U, (7,), in [N·m] (not saturated).
    """
    q, v = x[:NQ], x[NQ:]
    z, zd = q - q_ref, v - qd_ref
    a = qdd_ref - k1 * k2 * z - (k1 + k2) * zd
    return arm.mass_matrix(q) @ a + arm.nonlinear_effects(q, v)
