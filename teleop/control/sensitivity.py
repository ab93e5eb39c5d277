"""The exact gradient's replay: the replay state and ∂X_P/∂D̂ integrated as one ODE, (27)-(29).

Between the shifted command instants the sensitivity S = ∂X_P/∂D̂ follows (27),
Ṡ = ∂f0/∂X · S with ∂f0/∂X = [[0, I], [∂q̈/∂q, ∂q̈/∂q̇]]; at each instant it jumps by
−[0; M(q)⁻¹ ΔU] (29); it starts at 0 (28). The augmented state [q, q̇, S_q, S_q̇] (28,) is
integrated with the classical RK4 step (:func:`teleop.control.integrate.rk4_step`), in equal
steps of at most ``max_step_s`` per held segment.

Every operation has a fixed order, so that the compiled kernel (``teleop_rk4_exact`` in
``rk4_kernel.cpp``) repeats it bit for bit. ∂q̈/∂q, ∂q̈/∂q̇, M⁻¹ and q̈ come from one Pinocchio
``computeABADerivatives``: its q̈ is the articulated-body acceleration it computes along the
way, which can differ from a separate ``aba`` call's in the last bits. Each matrix-vector
product is an elementwise product summed along the row from the first column
(``add.accumulate``), not BLAS, whose order depends on the build and the CPU. The jump's M⁻¹ is
the one of the derivatives at the jump's state.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from teleop.control.history import Segment
from teleop.control.integrate import rk4_step, substeps, workspace
from teleop.robot.arm import NQ, ArmModel

#: Where the upper triangle of a (7, 7) matrix is (diagonal included).
_UPPER = np.triu(np.ones((NQ, NQ), dtype=bool))


def row_sums(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """a @ x with each row's products summed in order from the first column."""
    return np.add.accumulate(a * x, axis=1)[:, -1]


def derivatives(
    arm: ArmModel, y: np.ndarray, u: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """At y's (q, q̇) under u: q̈ (7,), J = [∂q̈/∂q, ∂q̈/∂q̇] (7, 14) with the damping's part, and
    M⁻¹ (7, 7) mirrored from the upper triangle Pinocchio fills (plus 0.0: −0.0 becomes +0.0)."""
    q, v = y[:NQ], y[NQ : 2 * NQ]
    d = arm.damping_Nms_per_rad
    tau = np.subtract(u, np.multiply(d, v))
    data = arm.data
    ddq_dq, ddq_dv, minv = pin.computeABADerivatives(arm.model, data, q, v, tau)
    a = np.array(data.ddq)
    minv = np.add(np.where(_UPPER, minv, minv.T), 0.0)
    jac = np.empty((NQ, 2 * NQ))
    jac[:, :NQ] = ddq_dq
    np.subtract(ddq_dv, np.multiply(minv, d), out=jac[:, NQ:])
    return a, jac, minv


def slope(arm: ArmModel, y: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The augmented field: [q̇, q̈, S_q̇, J S] at y (28,)."""
    a, jac, _ = derivatives(arm, y, u)
    return np.concatenate((y[NQ : 2 * NQ], a, y[3 * NQ :], row_sums(jac, y[2 * NQ :])))


def jump(arm: ArmModel, y: np.ndarray, u: np.ndarray, du: np.ndarray) -> np.ndarray:
    """−M(q)⁻¹ ΔU at y: what S_q̇ gains at a shifted command instant (29)."""
    _, _, minv = derivatives(arm, y, u)
    return np.negative(row_sums(minv, du))


def exact_plan(
    segments: Sequence[Segment], max_step_s: float, start_jump: np.ndarray | None
) -> list[tuple[np.ndarray, np.ndarray | None, float, int]]:
    """(u, ΔU at the segment's start or None, h, n) per segment: n equal steps h ≤ max_step_s."""
    plan = []
    for i, seg in enumerate(segments):
        du = start_jump if i == 0 else seg.u - segments[i - 1].u
        length = seg.end_s - seg.start_s
        n = substeps(length, max_step_s)
        plan.append((seg.u, du, length / n, n))
    return plan


def run_numpy(arm: ArmModel, xs: np.ndarray, plan) -> np.ndarray:
    """The plan in NumPy from the augmented state ``xs`` (28,); returns the end state."""
    xs = np.array(xs, dtype=float)

    def f(y: np.ndarray, u: np.ndarray) -> np.ndarray:
        return slope(arm, y, u)

    for u, du, h, n in plan:
        if du is not None:
            xs[3 * NQ :] += jump(arm, xs, u, du)
        for _ in range(n):
            xs = rk4_step(f, xs, u, h)
    return xs


def replay_exact(
    arm: ArmModel,
    x_start: np.ndarray,
    segments: Sequence[Segment],
    max_step_s: float,
    start_jump: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """X_P at the end of ``segments`` from ``x_start`` (14,) and its exact ∂X_P/∂D̂, each (14,):
    in the compiled kernel if it is loaded, else in NumPy (the same bits).

    ``start_jump`` is ΔU of a shifted command instant exactly at the window start, if any.
    """
    plan = exact_plan(segments, max_step_s, start_jump)
    xs = np.concatenate((np.asarray(x_start, dtype=float), np.zeros(2 * NQ)))
    kern = workspace(arm).kernel
    xs = run_numpy(arm, xs, plan) if kern is None else kern.exact(xs, plan)
    return xs[: 2 * NQ].copy(), xs[2 * NQ :].copy()


__all__ = ["derivatives", "exact_plan", "jump", "replay_exact", "row_sums", "run_numpy", "slope"]
