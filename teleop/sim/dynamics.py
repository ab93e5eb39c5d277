"""The simulated Baxter right arm: RK4 physics with torque saturation and joint-limit stops.

The plant integrates f0, eq. (3), with the URDF damping, at a fixed physics rate
(:class:`teleop.sim.plant.Plant` does the stepping, splitting steps at arrival instants).

Applied torque: each command is clamped to the effort limits. Joint position limits are enforced
physically by stiff damped springs beyond each limit (a "hard stop" model): past a limit the
joint feels −k (q − q_lim) − b q̇, unclamped, as a mechanical stop would push back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from teleop.control.integrate import rk4_step, workspace
from teleop.errors import ConfigError
from teleop.robot.arm import NQ, ArmModel
from teleop.settings.flags import flag


@dataclass(frozen=True)
class PlantConfig:
    """Physics parameters.

    Attributes:
        physics_rate_hz: Rate of the fixed RK4 grid, in [Hz].
        limit_stiffness_Nm_per_rad: Stiffness k of the joint-limit stops, in [N·m/rad].
        limit_damping_Nms_per_rad: Damping b of the joint-limit stops, in [N·m·s/rad].
    """

    physics_rate_hz: float = flag(1000.0, name="--physics-rate", help="RK4 physics rate [Hz]")
    limit_stiffness_Nm_per_rad: float = 500.0
    limit_damping_Nms_per_rad: float = 10.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.physics_rate_hz) and self.physics_rate_hz > 0):
            raise ConfigError("physics_rate_hz", self.physics_rate_hz, "must be finite and > 0")
        for name in ("limit_stiffness_Nm_per_rad", "limit_damping_Nms_per_rad"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ConfigError(name, v, "must be finite and >= 0")

    @property
    def dt_s(self) -> float:
        """The physics step, in [s]."""
        return 1.0 / self.physics_rate_hz


class PlantDynamics:
    """ẋ of the physical arm for a commanded torque: saturation, damping, limit stops."""

    def __init__(self, arm: ArmModel, config: PlantConfig) -> None:
        self.arm = arm
        self.config = config
        self._lim = arm.effort_limit_Nm
        self._neg_lim = -arm.effort_limit_Nm
        self._rk4 = workspace(arm)

    def saturate(self, tau: np.ndarray) -> np.ndarray:
        """Clamp to the effort limits, (7,), in [N·m]; the caller rejects non-finite torques."""
        # np.clip(tau, -lim, lim), value for value, without np.clip's Python wrapper.
        return np.minimum(np.maximum(tau, self._neg_lim), self._lim)

    def limit_torque(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Torque of the joint-limit stops at (q, q̇), (7,), in [N·m]; zero inside the limits."""
        c = self.config
        over = np.maximum(q - self.arm.upper_limit_rad, 0.0)
        under = np.minimum(q - self.arm.lower_limit_rad, 0.0)
        engaged = (over > 0) | (under < 0)
        return -c.limit_stiffness_Nm_per_rad * (over + under) - np.where(
            engaged, c.limit_damping_Nms_per_rad * v, 0.0
        )

    def __call__(self, x: np.ndarray, tau_applied: np.ndarray) -> np.ndarray:
        q, v = x[:NQ], x[NQ:]
        return np.concatenate(
            (v, self.arm.acceleration(q, v, tau_applied + self.limit_torque(q, v)))
        )

    def step(self, x: np.ndarray, tau_applied: np.ndarray, h: float) -> np.ndarray:
        """``rk4_step(self, x, tau_applied, h)``, bit for bit, and mostly without the stops.

        Inside the limits (closed) the stops' torque is −0.0 on every joint, and τ + (−0.0) = τ
        exactly, so while every stage of a step stays inside, the step is the arm's own f0 step,
        done by the allocation-free workspace. A step with a stage outside (or a NaN) is redone
        with the stops by the reference :func:`~teleop.control.integrate.rk4_step`.
        """
        ws = self._rk4
        ws.load(x)
        if ws.plant_step(tau_applied, h):  # x, then stages 2-4, inside the limits
            return ws.x.copy()
        return rk4_step(self, x, tau_applied, h)
