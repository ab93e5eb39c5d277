"""RK4 integration of the arm's state-space model f0, eq. (3), under a held input.

:func:`rk4_step` is the reference: one classical step of any vector field. The predictor, the
replay and the plant integrate f0 with :class:`Rk4Workspace` instead, which does the very same
floating-point operations in the same order (so the results agree bit for bit) without
allocating: the four stages live in one preallocated (4, 21) array whose row i is
[q_i, q̇_i, q̈_i], so that row i's first 14 entries are the stage state Y_i = [q_i, q̇_i] and its
last 14 the stage slope K_i = f0(Y_i) = [q̇_i, q̈_i], both as views, and every vector operation
writes into a buffer. When the compiled kernel is built (:mod:`teleop.control.kernel`), the
workspace's steps run there instead, on the same array, with the same operations in the same
order and Pinocchio's own ``aba`` (compiled in the kernel for the arm's revolute-Z joints): the
result is again the same bit for bit, which each workspace checks as it is made (a kernel that
disagrees is not used).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from math import ceil
from weakref import WeakKeyDictionary

import numpy as np
import pinocchio as pin

from teleop.control import kernel
from teleop.control.history import STEP_COUNT_SLACK, HeldInputHistory
from teleop.robot.arm import NQ, ArmModel

Dynamics = Callable[[np.ndarray, np.ndarray], np.ndarray]


def rk4_step(f: Dynamics, x: np.ndarray, u: np.ndarray, h: float) -> np.ndarray:
    """One classical Runge-Kutta step of ẋ = f(x, u) with u held over the step.

    Args:
        f: The vector field f(x, u).
        x: State at the start of the step.
        u: Input held over the step.
        h: Step length, in [s].

    Returns:
        The state after ``h``.
    """
    k1 = f(x, u)
    k2 = f(x + 0.5 * h * k1, u)
    k3 = f(x + 0.5 * h * k2, u)
    k4 = f(x + h * k3, u)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def substeps(length_s: float, max_step_s: float) -> int:
    """How many equal RK4 steps cover ``length_s`` with none longer than ``max_step_s``."""
    return max(1, ceil(length_s / max_step_s - STEP_COUNT_SLACK))


class Rk4Workspace:
    """:func:`rk4_step` of f0 (the arm's eq. (3), damping included) without allocation.

    The state being integrated lives in :attr:`x` (a view, (14,)); :meth:`steps` advances it in
    place. Each arithmetic operation is the one :func:`rk4_step` with ``arm.f0`` performs, on the
    same operands in the same order, so the result is the same bit for bit. Not reentrant and
    not thread-safe (as the arm's Pinocchio data it uses): one per arm, see :func:`workspace`.

    Args:
        arm: The arm model (its Pinocchio ``data`` is used as scratch).
    """

    def __init__(self, arm: ArmModel) -> None:
        self.model, self.data = arm.model, arm.data
        self.damping = arm.damping_Nms_per_rad
        self.upper, self.lower = arm.upper_limit_rad, arm.lower_limit_rad
        b = np.zeros((4, 3 * NQ))
        self.rows = b
        self.x = b[0, : 2 * NQ]
        self.y = [b[i, : 2 * NQ] for i in range(4)]
        self.k = [b[i, NQ:] for i in range(4)]
        self.q = [b[i, :NQ] for i in range(4)]
        self.v = [b[i, NQ : 2 * NQ] for i in range(4)]
        self.a = [b[i, 2 * NQ :] for i in range(4)]
        self.stage_q = b[1:, :NQ]
        self.tau = np.empty(NQ)
        self.tmp = np.empty(2 * NQ)
        self.acc = np.empty(2 * NQ)
        self.inside = np.empty((2, 3, NQ), dtype=bool)
        self.inside_x = np.empty((2, NQ), dtype=bool)
        self.c, self.h, self.h6, self.two = (np.array(0.0) for _ in range(4))
        self.two[...] = 2.0
        self.h_set: float | None = None  # the h that c, h and h6 hold
        self.k12 = b[1:3, NQ:]  # [k2; k3], (2, 14)
        self.twice = np.empty((2, 2 * NQ))
        lib = kernel.library()
        self.kernel = (
            None
            if lib is None
            else kernel.Rk4Kernel(lib, arm.model, self.damping, b, self.lower, self.upper)
        )
        if self.kernel is not None and not self._kernel_agrees():
            self.kernel = None
            kernel.disagrees()  # says so once (or raises: TELEOP_KERNEL=required)

    def _kernel_agrees(self) -> bool:
        """Whether a few RK4 steps in the kernel give NumPy's numbers bit for bit, stages
        included (the kernel compiles Pinocchio's dynamics itself; this installation's
        compiler and Pinocchio build decide whether they match). Leaves the rows zeroed."""
        rng = np.random.default_rng(0)
        x0 = np.concatenate(((self.lower + self.upper) / 2, rng.uniform(-1, 1, NQ)))
        plan = [(rng.uniform(-20, 20, NQ), 0.005, 2), (rng.uniform(-20, 20, NQ), 0.01, 1)]
        results = []
        for run in (self.run_numpy, self.kernel.run):  # type: ignore[union-attr]
            self.rows[:] = 0.0
            self.x[:] = x0
            run(plan)
            results.append(self.rows.copy())
        self.rows[:] = 0.0
        return bool(np.array_equal(results[0], results[1]))

    def load(self, x: np.ndarray) -> None:
        """Set the state to ``x`` = [q, q̇] (14,)."""
        self.x[:] = x

    def steps(self, u: np.ndarray, h: float, n: int) -> None:
        """``n`` RK4 steps of length ``h`` under the held input ``u`` (7,), in place."""
        self.run(((u, h, n),))

    def run(self, plan: Iterable[tuple[np.ndarray, float, int]]) -> None:
        """For each (u, h, n) of ``plan`` in turn, ``n`` RK4 steps of length ``h`` under the
        held input ``u`` (7,), in place: in the compiled kernel if it is loaded, else in NumPy
        (the same operations in the same order)."""
        if self.kernel is None:
            self.run_numpy(plan)
        else:
            self.kernel.run(plan)

    def run_numpy(self, plan: Iterable[tuple[np.ndarray, float, int]]) -> None:
        """:meth:`run` in NumPy, whether or not the kernel is loaded."""
        mul, add, sub, aba = np.multiply, np.add, np.subtract, pin.aba
        model, data, d, tau, tmp, acc = (
            self.model,
            self.data,
            self.damping,
            self.tau,
            self.tmp,
            self.acc,
        )
        c, hh, h6, two, k12, twice = self.c, self.h, self.h6, self.two, self.k12, self.twice
        twice1, twice2 = twice
        q0, q1, q2, q3 = self.q
        v0, v1, v2, v3 = self.v
        a0, a1, a2, a3 = self.a
        x, y1, y2, y3 = self.y
        k0, k1, k2, k3 = self.k
        h_set = self.h_set
        for u, h, n in plan:
            if h != h_set:
                # The scalars as 0-d arrays: NumPy multiplies by them exactly as by the Python
                # float, and faster; the outputs are positional for the same reason.
                c[...] = 0.5 * h
                hh[...] = h
                h6[...] = h / 6.0
                h_set = self.h_set = h
            for _ in range(n):
                # k1 = f0(x, u): q̈ = aba(q, q̇, u − d ⊙ q̇)
                mul(d, v0, tau)
                sub(u, tau, tau)
                a0[...] = aba(model, data, q0, v0, tau)
                # k2 = f0(x + (h/2) k1, u)
                mul(k0, c, tmp)
                add(x, tmp, y1)
                mul(d, v1, tau)
                sub(u, tau, tau)
                a1[...] = aba(model, data, q1, v1, tau)
                # k3 = f0(x + (h/2) k2, u)
                mul(k1, c, tmp)
                add(x, tmp, y2)
                mul(d, v2, tau)
                sub(u, tau, tau)
                a2[...] = aba(model, data, q2, v2, tau)
                # k4 = f0(x + h k3, u)
                mul(k2, hh, tmp)
                add(x, tmp, y3)
                mul(d, v3, tau)
                sub(u, tau, tau)
                a3[...] = aba(model, data, q3, v3, tau)
                # x + (h/6) (((k1 + 2 k2) + 2 k3) + k4); 2 k2 and 2 k3 as one operation
                mul(k12, two, twice)
                add(k0, twice1, acc)
                add(acc, twice2, acc)
                add(acc, k3, acc)
                mul(acc, h6, acc)
                add(x, acc, x)

    def inside_limits(self, stages: bool) -> bool:
        """Whether every joint lies within its position limits (closed interval; False for a
        NaN): in the state (``stages`` False: call it before a step, for stage 1), or in stages
        2-4 of the last step (``stages`` True)."""
        q, ins = (self.stage_q, self.inside) if stages else (self.q[0], self.inside_x)
        np.less_equal(q, self.upper, ins[0])
        np.greater_equal(q, self.lower, ins[1])
        return np.count_nonzero(ins) == ins.size  # ins.all(), without its Python wrapper

    def plant_step(self, u: np.ndarray, h: float) -> bool:
        """``inside_limits(False)``, then ``steps(u, h, 1)`` and ``inside_limits(True)``: one
        step if the state lies within the limits; whether it and every stage did."""
        if self.kernel is not None:
            return self.kernel.plant_step(u, h)
        if not self.inside_limits(stages=False):
            return False
        self.steps(u, h, 1)
        return self.inside_limits(stages=True)

    def run_arrays(self, us: np.ndarray, hs: np.ndarray, ns: np.ndarray) -> None:
        """:meth:`run` for a plan given as arrays (``HeldInputHistory.plan``): ``us`` (m, 7),
        ``hs`` (m,), ``ns`` (m,); the kernel takes them as they are."""
        if self.kernel is None:
            self.run_numpy(zip(us, hs.tolist(), ns.tolist(), strict=True))
        else:
            self.kernel.run_arrays(us, hs, ns)


_WORKSPACES: WeakKeyDictionary[ArmModel, Rk4Workspace] = WeakKeyDictionary()


def workspace(arm: ArmModel) -> Rk4Workspace:
    """The arm's RK4 workspace, made on first use and kept as long as the arm."""
    ws = _WORKSPACES.get(arm)
    if ws is None:
        ws = _WORKSPACES[arm] = Rk4Workspace(arm)
    return ws


def integrate_window(
    arm: ArmModel,
    x: np.ndarray,
    history: HeldInputHistory,
    a_s: float,
    b_s: float,
    shift_s: float,
    max_step_s: float,
) -> np.ndarray:
    """Integrate f0 from ``x`` over [``a_s``, ``b_s``] under the held signal s ↦ U(s −
    ``shift_s``) of ``history``.

    Each held interval (``HeldInputHistory.plan``) is integrated with its own input, in equal
    RK4 steps of at most ``max_step_s``; an interval is never straddled by a step, so the
    zero-order hold is exact.

    Returns:
        The state at ``b_s``, (14,) (a new array).
    """
    ws = workspace(arm)
    ws.load(x)
    ws.run_arrays(*history.plan(a_s, b_s, shift_s, max_step_s))
    return ws.x.copy()
