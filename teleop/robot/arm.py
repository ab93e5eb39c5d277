"""The Baxter right arm as a 7-DOF Pinocchio model, with the URDF's joint damping.

Implements the paper's model (1)-(3): M(q) q̈ + N(q, q̇) = τ with N = C(q, q̇) q̇ + G(q). The URDF
gives every arm joint a viscous damping of 0.7 N·m·s/rad, which Pinocchio's ``aba``/``rnea``
ignore; it is added here to N (so N = C q̇ + G + d ⊙ q̇) and to the forward dynamics, for the
plant and the controller's model alike (docs/numerics.md, "Joint damping": without it the
paper's Fig. 2 ordering does not reproduce).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from teleop.robot.urdf import baxter_urdf_path

ARM_JOINTS: tuple[str, ...] = (
    "right_s0",
    "right_s1",
    "right_e0",
    "right_e1",
    "right_w0",
    "right_w1",
    "right_w2",
)
NQ = len(ARM_JOINTS)


@dataclass(frozen=True, eq=False)
class ArmModel:
    """The reduced right-arm model, its limits and a Pinocchio workspace.

    The class holds constants only, plus ``data``: Pinocchio's scratch workspace, which every
    call overwrites. An ``ArmModel`` is therefore not safe to share between threads; make one
    per thread with :func:`load_arm`.

    Attributes:
        model: Reduced Pinocchio model, nq = nv = 7, joints ``ARM_JOINTS`` in order.
        data: Pinocchio workspace for ``model``.
        full_model: The whole Baxter model (19 DOF), for visualisation.
        arm_index_in_full: Index in the full configuration vector of each arm joint, shape (7,).
        damping_Nms_per_rad: Viscous joint damping d, shape (7,), in [N·m·s/rad].
        effort_limit_Nm: Torque limits, shape (7,), in [N·m].
        velocity_limit_rad_s: Speed limits, shape (7,), in [rad/s].
        lower_limit_rad: Lower position limits, shape (7,), in [rad].
        upper_limit_rad: Upper position limits, shape (7,), in [rad].
        urdf_path: The URDF the model was built from.
    """

    model: pin.Model
    data: pin.Data
    full_model: pin.Model
    arm_index_in_full: np.ndarray
    damping_Nms_per_rad: np.ndarray
    effort_limit_Nm: np.ndarray
    velocity_limit_rad_s: np.ndarray
    lower_limit_rad: np.ndarray
    upper_limit_rad: np.ndarray
    urdf_path: Path
    joint_names: tuple[str, ...] = field(default=ARM_JOINTS)

    @property
    def nq(self) -> int:
        """Number of arm joints (7)."""
        return NQ

    # --- the paper's model ---------------------------------------------------------------

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q), shape (7, 7), symmetric positive definite, in [kg·m²]."""
        return pin.crba(self.model, self.data, q).copy()

    def nonlinear_effects(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """N(q, q̇) = C(q, q̇) q̇ + G(q) + d ⊙ q̇, eq. (2) with the URDF damping, in [N·m]."""
        return pin.nonLinearEffects(self.model, self.data, q, v) + self.damping_Nms_per_rad * v

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """G(q), the torque that holds the arm still at q, shape (7,), in [N·m]."""
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def acceleration(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """q̈ = M(q)⁻¹ (τ − N(q, q̇)), the lower half of f0 in eq. (3), in [rad/s²]."""
        return pin.aba(self.model, self.data, q, v, tau - self.damping_Nms_per_rad * v)

    def f0(self, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Ẋ = f0(X, U), eq. (3), for X = [q, q̇] (14,) and U = τ (7,)."""
        q, v = x[:NQ], x[NQ:]
        return np.concatenate((v, self.acceleration(q, v, tau)))

    def acceleration_derivatives(
        self, q: np.ndarray, v: np.ndarray, tau: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """∂q̈/∂q, ∂q̈/∂q̇ and ∂q̈/∂τ = M⁻¹ at (q, q̇, τ), each (7, 7), damping included.

        Pinocchio returns views into ``data``; these are copies.
        """
        d = self.damping_Nms_per_rad
        dq, dv, minv = pin.computeABADerivatives(self.model, self.data, q, v, tau - d * v)
        minv = np.array(minv)
        # computeABADerivatives leaves only the upper triangle of Minv filled.
        minv = np.triu(minv) + np.triu(minv, 1).T
        return np.array(dq), np.array(dv) - minv * d[np.newaxis, :], minv

    def full_configuration(self, q: np.ndarray) -> np.ndarray:
        """The full 19-DOF Baxter configuration with the arm at q and the rest at neutral."""
        qf = pin.neutral(self.full_model)
        qf[self.arm_index_in_full] = q
        return qf


def load_arm(urdf: Path | None = None) -> ArmModel:
    """Build the right-arm model from the Baxter URDF.

    Args:
        urdf: Path of a Baxter URDF; defaults to the one example-robot-data ships.

    Returns:
        The reduced model with every non-right-arm joint locked at neutral.
    """
    path = Path(urdf) if urdf is not None else baxter_urdf_path()
    full = pin.buildModelFromUrdf(str(path))
    keep = {full.getJointId(name) for name in ARM_JOINTS}
    lock = [j for j in range(1, full.njoints) if j not in keep]
    model = pin.buildReducedModel(full, lock, pin.neutral(full))
    names = tuple(model.names[1:])
    if names != ARM_JOINTS:
        raise ValueError(f"reduced model joints {names} differ from {ARM_JOINTS}")
    idx = np.array([full.idx_qs[full.getJointId(n)] for n in ARM_JOINTS])
    return ArmModel(
        model=model,
        data=model.createData(),
        full_model=full,
        arm_index_in_full=idx,
        damping_Nms_per_rad=np.array(model.damping, dtype=float),
        effort_limit_Nm=np.array(model.effortLimit, dtype=float),
        velocity_limit_rad_s=np.array(model.velocityLimit, dtype=float),
        lower_limit_rad=np.array(model.lowerPositionLimit, dtype=float),
        upper_limit_rad=np.array(model.upperPositionLimit, dtype=float),
        urdf_path=path,
    )
