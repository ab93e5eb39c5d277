"""The delay estimator: replay (21)-(22), its sensitivity to D̂ (26)-(32), update law (33)-(34).

At time t the last β seconds are replayed from the measured X(t − β) under the held input shifted
by the estimate, U_P(s) = U(s − D̂). If D̂ = D the replay ends exactly at the measured X(t), (24);
the estimate descends the gradient of J = ½ |X_P(1, t, D̂) − X(t)|², (25).

With a held input the shifted signal is piecewise constant, so U̇_P in (26)-(29) is a sum of
impulses at the shifted command instants s_j = t_j + D̂ with weights ΔU_j = U_j − U_{j−1}. Each
impulse makes ∂X_P/∂D̂ jump by −[0; M(q_P(s_j))⁻¹ ΔU_j] (docs/numerics.md). Three ways to get
∂X_P/∂D̂(1, t, D̂), selectable:

- ``identity``: Φ0 ≈ I in (29) (the paper's choice): the sum of those jumps, unpropagated;
- ``finite-difference``: eq. (91), (X_P(D̂ + h) − X_P(D̂)) / h, one more replay;
- ``exact``: integrate the sensitivity ODE (27)-(28) alongside the replay, with the jumps as
  its forcing and ∂f0/∂X from Pinocchio's ``computeABADerivatives``.

When a shifted command instant falls exactly on the window's start (D̂ and β multiples of the
command period), X_P is not differentiable in D̂ there; the sensitivities are the derivative
from the right (D̂ increasing), which counts that instant's jump and not one exactly at t.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from teleop.control import sensitivity
from teleop.control.history import HeldInputHistory, Segment
from teleop.control.integrate import integrate_window, workspace
from teleop.control.linalg import solve
from teleop.errors import ConfigError
from teleop.robot.arm import NQ, ArmModel
from teleop.settings.flags import flag

GradientMode = Literal["identity", "finite-difference", "exact"]
GRADIENT_MODES: tuple[str, ...] = ("identity", "finite-difference", "exact")


@dataclass(frozen=True)
class EstimatorConfig:
    """Parameters of the delay update law.

    Attributes:
        gamma: Adaptation rate γ > 0 of (33), in [1/s] (J is dimensionless here).
        beta_s: Replay length β > 0 of (21), in [s].
        d_min_s: Lower projection bound D_min ≥ 0 of (33), in [s].
        d_max_s: Upper projection bound D_max > D_min, in [s].
        gradient: How ∂X_P/∂D̂ is computed: "identity", "finite-difference" or "exact".
        fd_step_s: h of (91), in [s]; ``None`` means the controller's command period.
        max_step_s: Longest RK4 step of the replay, in [s].
    """

    gamma: float = flag(40.0, help="adaptation rate γ of (33) [1/s]")
    beta_s: float = flag(0.1, name="--beta", help="replay length β of (21) [s]")
    d_min_s: float = flag(0.0, name="--d-min", help="projection lower bound D_min [s]")
    d_max_s: float = flag(2.0, name="--d-max", help="projection upper bound D_max [s]")
    gradient: str = flag("identity", choices=GRADIENT_MODES, help="how ∂X_P/∂D̂ is computed")
    fd_step_s: float | None = None
    max_step_s: float = 0.01

    def __post_init__(self) -> None:
        if not (np.isfinite(self.gamma) and self.gamma > 0):
            raise ConfigError("gamma", self.gamma, "must be finite and > 0")
        if not (np.isfinite(self.beta_s) and self.beta_s > 0):
            raise ConfigError("beta_s", self.beta_s, "must be finite and > 0")
        if not (np.isfinite(self.d_min_s) and self.d_min_s >= 0):
            raise ConfigError("d_min_s", self.d_min_s, "must be finite and >= 0")
        if not (np.isfinite(self.d_max_s) and self.d_max_s > self.d_min_s):
            raise ConfigError(
                "d_max_s", self.d_max_s, f"must be finite and > d_min_s={self.d_min_s}"
            )
        if self.gradient not in GRADIENT_MODES:
            raise ConfigError("gradient", self.gradient, f"must be one of {GRADIENT_MODES}")
        if self.fd_step_s is not None and not (np.isfinite(self.fd_step_s) and self.fd_step_s > 0):
            raise ConfigError("fd_step_s", self.fd_step_s, "must be finite and > 0")
        if not (np.isfinite(self.max_step_s) and self.max_step_s > 0):
            raise ConfigError("max_step_s", self.max_step_s, "must be finite and > 0")


@dataclass(frozen=True)
class ReplayResult:
    """What one replay produced.

    Attributes:
        x_end: X_P(1, t, D̂), (14,).
        sensitivity: ∂X_P/∂D̂(1, t, D̂), (14,), in [state units / s].
    """

    x_end: np.ndarray
    sensitivity: np.ndarray


def _jump(arm: ArmModel, q: np.ndarray, du: np.ndarray) -> np.ndarray:
    """−[0; M(q)⁻¹ ΔU]: the jump of ∂X_P/∂D̂ at a shifted command instant, from (29)."""
    out = np.zeros(2 * NQ)
    out[NQ:] = -solve(arm.mass_matrix(q), du)
    return out


def replay(
    arm: ArmModel,
    x_start: np.ndarray,
    t0_s: float,
    t1_s: float,
    d_hat_s: float,
    history: HeldInputHistory,
    max_step_s: float,
) -> np.ndarray:
    """X_P(1, t, D̂), eq. (21): integrate from X(t − β) over [t − β, t] under U(s − D̂), (22)."""
    return integrate_window(arm, x_start, history, t0_s, t1_s, d_hat_s, max_step_s)


def replay_identity(
    arm: ArmModel,
    x_start: np.ndarray,
    plan: tuple[np.ndarray, np.ndarray, np.ndarray],
    start_jump: np.ndarray | None = None,
) -> ReplayResult:
    """Replay with ∂X_P/∂D̂ from (29) with Φ0 ≈ I: the jumps summed without propagation.

    ``plan`` is the window's held-input plan (``us``, ``hs``, ``ns``: ``HeldInputHistory.plan``);
    ``start_jump`` is ΔU of a shifted command instant exactly at the window start, if any.
    """
    ws = workspace(arm)
    ws.load(x_start)
    q = ws.x[:NQ]
    s = np.zeros(2 * NQ) if start_jump is None else _jump(arm, q, start_jump)
    # A jump is zero in its position half, so only the velocity half of s ever changes.
    sv = s[NQ:]
    us, hs, ns = plan
    for k in range(len(hs)):
        if k:
            sv += np.negative(solve(arm.mass_matrix(q), us[k] - us[k - 1]))
        ws.run_arrays(us[k : k + 1], hs[k : k + 1], ns[k : k + 1])
    return ReplayResult(ws.x.copy(), s)


def replay_exact(
    arm: ArmModel,
    x_start: np.ndarray,
    segments: list[Segment],
    max_step_s: float,
    start_jump: np.ndarray | None = None,
) -> ReplayResult:
    """Replay with the exact sensitivity: integrate (27) from (28) ∂X_P/∂D̂(0) = 0, with the
    jumps (29) (:mod:`teleop.control.sensitivity`; compiled when the kernel is built).

    ``start_jump`` is ΔU of a shifted command instant exactly at the window start, if any.
    """
    x_end, s = sensitivity.replay_exact(arm, x_start, segments, max_step_s, start_jump)
    return ReplayResult(x_end, s)


def replay_with_sensitivity(
    arm: ArmModel,
    x_start: np.ndarray,
    t0_s: float,
    t1_s: float,
    d_hat_s: float,
    history: HeldInputHistory,
    config: EstimatorConfig,
    fd_step_s: float,
) -> ReplayResult:
    """X_P(1, t, D̂) and ∂X_P/∂D̂(1, t, D̂) by the configured gradient mode.

    Args:
        arm: The arm model.
        x_start: The measured X(t − β), (14,).
        t0_s: t − β, in [s].
        t1_s: t, in [s].
        d_hat_s: The estimate D̂, in [s].
        history: The commands sent so far.
        config: Estimator parameters (gradient mode, max step).
        fd_step_s: h of (91), in [s] (used by "finite-difference" only).
    """
    start_jump = history.jump_at(t0_s - d_hat_s)
    if config.gradient == "identity":
        plan = history.plan(t0_s, t1_s, d_hat_s, config.max_step_s)
        return replay_identity(arm, x_start, plan, start_jump)
    if config.gradient == "exact":
        segments = history.segments(t0_s, t1_s, d_hat_s)
        return replay_exact(arm, x_start, segments, config.max_step_s, start_jump)
    x_end = integrate_window(arm, x_start, history, t0_s, t1_s, d_hat_s, config.max_step_s)
    x_h = integrate_window(arm, x_start, history, t0_s, t1_s, d_hat_s + fd_step_s,
                           config.max_step_s)  # fmt: skip
    return ReplayResult(x_end, (x_h - x_end) / fd_step_s)  # (91)


def normalized_gradient_step(
    x_replay: np.ndarray, x_measured: np.ndarray, sensitivity: np.ndarray
) -> float:
    """ρ_D, eq. (34): −∂J/∂D̂ / (1 + |∂X_P/∂D̂|²), with ∂J/∂D̂ from (32)."""
    dj = float((x_replay - x_measured) @ sensitivity)  # (32)
    return -dj / (1.0 + float(sensitivity @ sensitivity))


def project_update(
    d_hat_s: float, rho: float, gamma: float, dt_s: float, d_min_s: float, d_max_s: float
) -> float:
    """One explicit-Euler step of (33), D̂' = γ Proj[D_min, D_max](D̂, ρ), over ``dt_s``.

    The discrete projection clips to the interval: at a bound, an update pointing outward is
    cancelled, as the continuous operator does.
    """
    return float(min(d_max_s, max(d_min_s, d_hat_s + dt_s * gamma * rho)))
